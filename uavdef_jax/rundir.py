"""The layout of a run dir and its checks, in one place.

A training run (`train.py`, `run_training`) writes:

    <run_dir>/config.yaml         the resolved config (CONFIG_FILE)
    <run_dir>/metrics.csv         one row per chunk (METRICS_FILE)
    <run_dir>/checkpoints/<chunk> orbax checkpoints (CHECKPOINT_DIR)
    <run_dir>/best_policy/<chunk> the best greedy policy so far (BEST_POLICY_DIR)

an evaluation (`uavdef_jax.evaluate`) adds `eval.json` (EVAL_FILE), `eval_<N>uav.json`
(`eval_copy_file`) and `figures/` (FIGURES_DIR); a multi-seed run (`train.py --seeds`)
is a dir of single-seed run dirs `seed_<seed>/` (`seed_run_dir`, `seed_dirs`) with
`sweep_eval.json` (SWEEP_EVAL_FILE) beside them. A policy dir written by
`uavdef_jax.export` holds `config.yaml`, `metrics.csv` and `policy/` (POLICY_DIR).
"""

from __future__ import annotations

import re
from pathlib import Path

from uavdef_jax.config import Config, computation_dict, config_differences, load_config

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
CHECKPOINT_DIR = "checkpoints"
BEST_POLICY_DIR = "best_policy"
EVAL_FILE = "eval.json"
FIGURES_DIR = "figures"
POLICY_DIR = "policy"  # in a policy dir (`uavdef_jax.export`): the actor's orbax checkpoint
SWEEP_EVAL_FILE = "sweep_eval.json"
SEED_DIR_PREFIX = "seed_"
WRITE_PROBE = ".write-test"
_SEED_DIR = re.compile(rf"{SEED_DIR_PREFIX}(\d+)")


class RunDirError(RuntimeError):
    """The run dir cannot be used as asked (would overwrite a run, nothing to resume, not
    writable, or its disk cannot hold the checkpoints)."""


class RunWriteError(RunDirError):
    """A file of the run could not be written (a full disk, a dir without write access)."""


def eval_copy_file(num_uavs: int) -> str:
    """The name of the copy of eval.json that a later evaluation at another size keeps."""
    return f"eval_{num_uavs}uav.json"


def prepare_run_dir(run_dir: Path, config: Config, resume: bool) -> None:
    """Check that `run_dir` can take a run of `config`: empty of runs, or with `resume`
    holding a run of the same computation.

    Raises RunDirError (nothing is written) otherwise.
    """
    config_path = run_dir / CONFIG_FILE
    if resume:
        if not config_path.exists():
            raise RunDirError(f"--resume: {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
        saved, wanted = computation_dict(load_config(config_path)), computation_dict(config)
        if saved != wanted:
            raise RunDirError(f"--resume: the config differs from the one saved in "
                              f"{str(config_path)!r} ({config_differences(saved, wanted)}); "
                              f"resume with the same config")
        return
    if config_path.exists() or (run_dir / METRICS_FILE).exists() or (
            run_dir / CHECKPOINT_DIR).exists():
        raise RunDirError(f"{str(run_dir)!r} already holds a run; pass --resume to continue "
                          f"it or choose another --run-dir (nothing was overwritten)")


def check_writable(directory: Path) -> None:
    """Raise `RunWriteError` unless files can be made in `directory` (made if missing)."""
    try:
        directory.mkdir(parents=True, exist_ok=True)
        probe = directory / WRITE_PROBE
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise RunWriteError(f"cannot write to run dir {str(directory)!r}: "
                            f"{error.strerror or error} (nothing was written)") from None


def load_run_config(run_dir: Path) -> Config:
    """The resolved config a run saved in `run_dir/config.yaml`.

    Raises:
        RunDirError: the run dir or its config file does not exist.
        ConfigError: the config file is invalid.
    """
    if not run_dir.is_dir():
        raise RunDirError(f"run dir {str(run_dir)!r} does not exist")
    if not (run_dir / CONFIG_FILE).is_file():
        raise RunDirError(f"run dir {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
    return load_config(run_dir / CONFIG_FILE)


def is_policy_dir(path: str | Path) -> bool:
    """Whether `path` looks like a policy dir written by `uavdef_jax.export`."""
    path = Path(path)
    return (path / CONFIG_FILE).is_file() and (path / POLICY_DIR).is_dir()


def seed_run_dir(run_dir: Path, seed: int) -> Path:
    """Where seed `seed` of a multi-seed run writes: `<run_dir>/seed_<seed>`."""
    return run_dir / f"{SEED_DIR_PREFIX}{seed}"


def seed_dirs(run_dir: Path) -> dict[int, Path]:
    """The `seed_<seed>` run dirs of a multi-seed run, by seed in increasing order.

    Raises RunDirError if `run_dir` does not exist or holds none.
    """
    if not run_dir.is_dir():
        raise RunDirError(f"run dir {str(run_dir)!r} does not exist")
    found = {int(match.group(1)): path for path in run_dir.iterdir()
             if path.is_dir() and (match := _SEED_DIR.fullmatch(path.name))}
    if not found:
        raise RunDirError(f"run dir {str(run_dir)!r} holds no {SEED_DIR_PREFIX}<seed> run "
                          f"dirs; train them with train.py --seeds ...")
    return dict(sorted(found.items()))
