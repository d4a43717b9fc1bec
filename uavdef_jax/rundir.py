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

While a command trains into a dir it holds the dir's lock, `<dir>/.lock` (LOCK_FILE,
`lock_run_dir`): a second command on the same dir is refused with the first one's
process id.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
from collections.abc import Callable, Iterator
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
LOCK_FILE = ".lock"  # holds the process id of the command training into the dir
_SEED_DIR = re.compile(rf"{SEED_DIR_PREFIX}(\d+)")


class RunDirError(RuntimeError):
    """The run dir cannot be used as asked (would overwrite a run, nothing to resume, not
    writable, or its disk cannot hold the checkpoints)."""


class RunWriteError(RunDirError):
    """A file of the run could not be written (a full disk, a dir without write access)."""


def eval_copy_file(num_uavs: int, scenario: str | None = None) -> str:
    """The name of the copy of eval.json that a later evaluation at another size (or in
    another scenario) keeps."""
    return f"eval_{num_uavs}uav.json" if scenario is None else f"eval_{scenario}.json"


def _checked(test: Callable[[Path], bool], path: Path) -> bool:
    """`test(path)` (`Path.exists`, `is_dir`, `is_file`), with the `OSError` of a path the
    OS refuses (a name too long, ENAMETOOLONG) as `RunDirError` naming the path."""
    try:
        return test(path)
    except OSError as error:
        raise RunDirError(f"cannot use the path {str(path)!r}: "
                          f"{error.strerror or error}") from None


def path_exists(path: Path) -> bool:
    """`path.exists()`; RunDirError naming the path where the OS refuses it."""
    return _checked(Path.exists, path)


def path_is_dir(path: Path) -> bool:
    """`path.is_dir()`; RunDirError naming the path where the OS refuses it."""
    return _checked(Path.is_dir, path)


def path_is_file(path: Path) -> bool:
    """`path.is_file()`; RunDirError naming the path where the OS refuses it."""
    return _checked(Path.is_file, path)


def prepare_run_dir(run_dir: Path, config: Config, resume: bool) -> None:
    """Check that `run_dir` can take a run of `config`: empty of runs, or with `resume`
    holding a run of the same computation.

    Raises RunDirError (nothing is written) otherwise.
    """
    config_path = run_dir / CONFIG_FILE
    if resume:
        if not path_exists(config_path):
            raise RunDirError(f"--resume: {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
        saved, wanted = computation_dict(load_config(config_path)), computation_dict(config)
        if saved != wanted:
            raise RunDirError(f"--resume: the config differs from the one saved in "
                              f"{str(config_path)!r} ({config_differences(saved, wanted)}); "
                              f"resume with the same config")
        return
    if any(path_exists(run_dir / name) for name in (CONFIG_FILE, METRICS_FILE, CHECKPOINT_DIR)):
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
    if not path_is_dir(run_dir):
        raise RunDirError(f"run dir {str(run_dir)!r} does not exist")
    if not path_is_file(run_dir / CONFIG_FILE):
        raise RunDirError(f"run dir {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
    return load_config(run_dir / CONFIG_FILE)


def is_policy_dir(path: str | Path) -> bool:
    """Whether `path` looks like a policy dir written by `uavdef_jax.export`."""
    path = Path(path)
    return path_is_file(path / CONFIG_FILE) and path_is_dir(path / POLICY_DIR)


def seed_run_dir(run_dir: Path, seed: int) -> Path:
    """Where seed `seed` of a multi-seed run writes: `<run_dir>/seed_<seed>`."""
    return run_dir / f"{SEED_DIR_PREFIX}{seed}"


def seed_dirs(run_dir: Path) -> dict[int, Path]:
    """The `seed_<seed>` run dirs of a multi-seed run, by seed in increasing order.

    Raises RunDirError if `run_dir` does not exist or holds none.
    """
    if not path_is_dir(run_dir):
        raise RunDirError(f"run dir {str(run_dir)!r} does not exist")
    found = {int(match.group(1)): path for path in run_dir.iterdir()
             if path.is_dir() and (match := _SEED_DIR.fullmatch(path.name))}
    if not found:
        raise RunDirError(f"run dir {str(run_dir)!r} holds no {SEED_DIR_PREFIX}<seed> run "
                          f"dirs; train them with train.py --seeds ...")
    return dict(sorted(found.items()))


def _lock_holder(lock: Path) -> str:
    """Who holds `lock`: ``process <pid>`` from the file, or ``another process``."""
    try:
        pid = lock.read_text().strip()
    except OSError:
        pid = ""
    return f"process {pid}" if pid.isdigit() else "another process"


def _open_lock(directory: Path) -> int:
    """A descriptor of `<directory>/.lock` on which this process holds the lock.

    RunDirError (naming the holder's process id) if another process holds it. A
    holder that ends removes the file, so the lock taken is checked to still be
    the file's; a file whose holder was killed is taken over (the kernel released
    its lock).
    """
    lock = directory / LOCK_FILE
    while True:
        descriptor = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(descriptor)
            raise RunDirError(
                f"run dir {str(directory)!r} is in use by {_lock_holder(lock)} (it holds "
                f"{str(lock)!r}); wait for it to end, or choose another --run-dir "
                f"(nothing was changed)") from None
        try:
            if os.stat(lock).st_ino == os.fstat(descriptor).st_ino:
                return descriptor
        except FileNotFoundError:
            pass
        os.close(descriptor)  # the holder removed the file as we opened it: again


def _write_pid(descriptor: int) -> None:
    """This process's id into the lock file, if the disk takes it (on a full disk the
    lock holds all the same; a refused process then names no id)."""
    with contextlib.suppress(OSError):
        os.ftruncate(descriptor, 0)
        os.write(descriptor, str(os.getpid()).encode())


@contextlib.contextmanager
def lock_run_dir(directory: Path) -> Iterator[None]:
    """Hold `directory`'s lock (made if missing) while the block runs.

    Raises RunDirError at once if another process holds it, RunWriteError if the
    dir cannot be made. The kernel releases the lock of a killed process; on exit
    the lock file is removed, and so is the dir if this call made it and nothing
    else was written there.
    """
    made = not path_exists(directory)
    try:
        directory.mkdir(parents=True, exist_ok=True)
        descriptor = _open_lock(directory)
    except OSError as error:
        raise RunWriteError(f"cannot write to run dir {str(directory)!r}: "
                            f"{error.strerror or error} (nothing was written)") from None
    try:
        _write_pid(descriptor)
        yield
    finally:
        with contextlib.suppress(OSError):
            (directory / LOCK_FILE).unlink()
        os.close(descriptor)
        if made:
            with contextlib.suppress(OSError):
                directory.rmdir()  # only if empty
