"""Export a run's policy to a small self-contained policy dir (`python -m uavdef_jax.export`).

The policy dir holds `config.yaml` (the run's resolved config), `metrics.csv`
(its training curves) and `policy/`: an orbax checkpoint in the layout of
`best_policy/<chunk>` with the actor parameters alone (item `policy`) and JSON
metadata (item `meta`: the source run and checkpoint, the chunk, the greedy
success it was selected with, and the checksums of the actor's arrays and of
config.yaml's bytes). `load_policy` reads it back and refuses a config.yaml
edited since. The export is built in a temporary sibling dir and renamed into
place, so a failed one leaves nothing behind. A non-empty output dir is only
replaced with `force`, and never when it is, is inside or holds a training run
(or holds another policy dir): the old dir is renamed aside, the new one renamed
in, and only then the old one deleted.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import orbax.checkpoint as ocp

from uavdef_jax.agents.ddpg import Params
from uavdef_jax.evaluation.outputs import enclosing_run, holds_run, runs_inside
from uavdef_jax.evaluation.policies import (
    CONFIG_CHECKSUM,
    LoadedPolicy,
    config_checksum,
    load_run_policy,
)
from uavdef_jax.rundir import CONFIG_FILE, METRICS_FILE, POLICY_DIR, RunDirError, is_policy_dir
from uavdef_jax.training.checkpoint import BEST, check_compatible, tree_checksums
from uavdef_jax.viz.curves import load_metrics


class ExportError(RuntimeError):
    """The output dir cannot be written as asked (it is not empty, or it is, holds or is
    inside a run)."""


def selected_greedy_success(meta: dict[str, Any], metrics: dict[str, np.ndarray]) -> float | None:
    """The greedy success rate (0..1) a checkpoint was selected with, or None if not logged.

    A best policy records it in its metadata; for another checkpoint it is the
    `greedy_success_rate` that metrics.csv logged at the checkpoint's chunk.
    """
    if "greedy_success_rate" in meta:
        return float(meta["greedy_success_rate"])
    rows = np.flatnonzero(metrics.get("chunk", np.empty(0)) == meta.get("chunks"))
    greedy = metrics.get("greedy_success_rate")
    if greedy is None or not rows.size or math.isnan(greedy[rows[-1]]):
        return None
    return float(greedy[rows[-1]])


def export_meta(run_dir: Path, loaded: LoadedPolicy, metrics: dict[str, np.ndarray]) -> dict:
    """The JSON metadata of an exported policy (`chunks` as in the run's checkpoints)."""
    return {
        "source_run_dir": str(run_dir),
        "source_checkpoint": str(loaded.checkpoint),
        "chunks": loaded.meta.get("chunks"),
        "greedy_success_rate": selected_greedy_success(loaded.meta, metrics),
        "greedy_eval_episodes": loaded.config.train.greedy_eval_episodes,
        "train_num_uavs": loaded.config.env.num_uavs,
    }


def save_policy(path: Path, actor_params: Params, meta: dict[str, Any], config: bytes) -> None:
    """Write the orbax checkpoint `path` with items `policy` (the actor) and `meta` (JSON,
    with the checksums of the actor's arrays and of `config`, the bytes of the policy
    dir's config.yaml, which `load_policy` verifies)."""
    meta = {**meta, "checksums": {"policy": tree_checksums(actor_params),
                                  CONFIG_CHECKSUM: config_checksum(config)}}
    with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as checkpointer:
        checkpointer.save(path.absolute(), args=ocp.args.Composite(
            policy=ocp.args.StandardSave(actor_params), meta=ocp.args.JsonSave(meta)))


def _check_out_dir(out_dir: Path, run_dir: Path, force: bool) -> None:
    """Raise ExportError unless `out_dir` may become the policy dir (see the module doc)."""
    if run_dir.resolve().is_relative_to(out_dir.resolve()):
        raise ExportError(f"output dir {str(out_dir)!r} holds the run {str(run_dir)!r}; "
                          f"choose another --out")
    enclosing = enclosing_run(out_dir)
    if enclosing is not None:
        raise ExportError(f"output dir {str(out_dir)!r} is inside {str(enclosing)!r}, which "
                          f"holds a training run or policy dir; choose an --out outside it")
    if not out_dir.exists() or (out_dir.is_dir() and not any(out_dir.iterdir())):
        return
    if not force:
        raise ExportError(f"output dir {str(out_dir)!r} already exists and is not empty; "
                          f"choose another --out or pass --force to replace it")
    if not out_dir.is_dir():
        return
    if holds_run(out_dir) and not is_policy_dir(out_dir):
        raise ExportError(f"output dir {str(out_dir)!r} holds a training run; --force "
                          f"replaces an exported policy dir or a dir of other files, never a "
                          f"run: choose another --out")
    inside = runs_inside(out_dir)
    if inside:
        raise ExportError(f"output dir {str(out_dir)!r} holds the training run or policy dir "
                          f"{str(inside[0])!r}; --force never replaces a dir that holds one: "
                          f"choose another --out")


def _replace(out_dir: Path, built: Path) -> None:
    """Rename the finished export `built` to `out_dir`. What `out_dir` held is renamed
    aside first, put back if the rename of `built` fails, and deleted once it succeeded."""
    aside = None
    if out_dir.exists() or out_dir.is_symlink():
        aside = built.with_name(f"{built.name}.replaced")
        os.replace(out_dir, aside)
    try:
        os.replace(built, out_dir)
    except BaseException:
        if aside is not None:
            os.replace(aside, out_dir)
        raise
    if aside is not None and aside.is_dir() and not aside.is_symlink():
        shutil.rmtree(aside)
    elif aside is not None:
        aside.unlink()


def export_policy(run_dir: str | Path, out_dir: str | Path,
                  checkpoint: str | Path | None = BEST, force: bool = False) -> Path:
    """Write the policy dir `out_dir` from a checkpoint of the run in `run_dir`.

    Args:
        run_dir: a dir written by `run_training` (config.yaml, metrics.csv, checkpoints).
        out_dir: the policy dir to create, outside every run dir and policy dir; it
            must not exist or be empty unless `force`.
        checkpoint: ``"best"`` (the best greedy policy), a checkpoint dir of the run,
            or None for the run's latest checkpoint.
        force: replace `out_dir` if it is an exported policy dir or a dir of other
            files (never a dir that is or holds a run, or holds a policy dir).

    Returns:
        `out_dir`, holding config.yaml, metrics.csv and policy/ (see the module doc).

    Raises:
        RunDirError, ConfigError: no usable run (config or metrics.csv missing or invalid).
        CheckpointError: no, partial or incompatible checkpoint.
        ExportError: `out_dir` is not empty (without `force`), is inside a run or policy
            dir, or is or holds a run.
        OSError: a path the OS refuses (a name too long), or a failed write.
    """
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if is_policy_dir(run_dir):
        raise RunDirError(f"{str(run_dir)!r} is already an exported policy dir, not a run")
    _check_out_dir(out_dir, run_dir, force)
    loaded = load_run_policy(run_dir, checkpoint)
    if "config" in loaded.meta:  # a full training checkpoint records its config
        check_compatible(loaded.checkpoint, loaded.config)
    try:
        metrics = load_metrics(run_dir / METRICS_FILE)
    except (OSError, ValueError) as error:
        raise RunDirError(f"run dir {str(run_dir)!r} has no usable {METRICS_FILE}: "
                          f"{error}") from None
    config = (run_dir / CONFIG_FILE).read_bytes()
    out_dir.absolute().parent.mkdir(parents=True, exist_ok=True)
    built = Path(tempfile.mkdtemp(prefix=f".{out_dir.absolute().name}.export-",
                                  dir=out_dir.absolute().parent))
    try:
        built.chmod(0o755)  # mkdtemp makes it private; the policy dir is meant to be shared
        (built / CONFIG_FILE).write_bytes(config)
        shutil.copyfile(run_dir / METRICS_FILE, built / METRICS_FILE)
        save_policy(built / POLICY_DIR, loaded.actor_params, export_meta(run_dir, loaded, metrics),
                    config)
        _replace(out_dir, built)
    except BaseException:
        shutil.rmtree(built, ignore_errors=True)
        raise
    return out_dir
