"""Export a run's policy to a small self-contained policy dir (`python -m uavdef_jax.export`).

The policy dir holds `config.yaml` (the run's resolved config), `metrics.csv`
(its training curves) and `policy/`: an orbax checkpoint in the layout of
`best_policy/<chunk>` with the actor parameters alone (item `policy`) and JSON
metadata (item `meta`: the source run and checkpoint, the chunk, the greedy
success it was selected with, the actor's checksums). `load_policy` reads it
back. The export is built in a temporary sibling dir and renamed into place, so
a failed one leaves nothing behind; a non-empty output dir is only replaced
with `force`.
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
from uavdef_jax.evaluation.policies import LoadedPolicy, load_run_policy
from uavdef_jax.rundir import CONFIG_FILE, METRICS_FILE, POLICY_DIR, RunDirError, is_policy_dir
from uavdef_jax.training.checkpoint import BEST, check_compatible, tree_checksums
from uavdef_jax.viz.curves import load_metrics


class ExportError(RuntimeError):
    """The output dir cannot be written as asked (it is not empty, or it holds the run)."""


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


def save_policy(path: Path, actor_params: Params, meta: dict[str, Any]) -> None:
    """Write the orbax checkpoint `path` with items `policy` (the actor) and `meta` (JSON,
    with the actor's checksums, which `evaluate` verifies)."""
    meta = {**meta, "checksums": {"policy": tree_checksums(actor_params)}}
    with ocp.Checkpointer(ocp.CompositeCheckpointHandler()) as checkpointer:
        checkpointer.save(path.absolute(), args=ocp.args.Composite(
            policy=ocp.args.StandardSave(actor_params), meta=ocp.args.JsonSave(meta)))


def _check_out_dir(out_dir: Path, run_dir: Path, force: bool) -> None:
    target, run = out_dir.resolve(), run_dir.resolve()
    if run.is_relative_to(target):
        raise ExportError(f"output dir {str(out_dir)!r} holds the run {str(run_dir)!r}; "
                          f"choose another --out")
    if out_dir.exists() and not force and (not out_dir.is_dir() or any(out_dir.iterdir())):
        raise ExportError(f"output dir {str(out_dir)!r} already exists and is not empty; "
                          f"choose another --out or pass --force to replace it")


def _replace(out_dir: Path, built: Path) -> None:
    """Move the finished export `built` to `out_dir`, removing what `out_dir` held."""
    if out_dir.is_dir() and not out_dir.is_symlink():
        shutil.rmtree(out_dir)
    elif out_dir.exists() or out_dir.is_symlink():
        out_dir.unlink()
    os.replace(built, out_dir)


def export_policy(run_dir: str | Path, out_dir: str | Path,
                  checkpoint: str | Path | None = BEST, force: bool = False) -> Path:
    """Write the policy dir `out_dir` from a checkpoint of the run in `run_dir`.

    Args:
        run_dir: a dir written by `run_training` (config.yaml, metrics.csv, checkpoints).
        out_dir: the policy dir to create; it must not exist or be empty unless `force`.
        checkpoint: ``"best"`` (the best greedy policy), a checkpoint dir of the run,
            or None for the run's latest checkpoint.
        force: replace whatever `out_dir` holds.

    Returns:
        `out_dir`, holding config.yaml, metrics.csv and policy/ (see the module doc).

    Raises:
        RunDirError, ConfigError: no usable run (config or metrics.csv missing or invalid).
        CheckpointError: no, partial or incompatible checkpoint.
        ExportError: `out_dir` is not empty (without `force`) or holds the run.
    """
    run_dir, out_dir = Path(run_dir), Path(out_dir)
    if is_policy_dir(run_dir):
        raise RunDirError(f"{str(run_dir)!r} is already an exported policy dir, not a run")
    loaded = load_run_policy(run_dir, checkpoint)
    if "config" in loaded.meta:  # a full training checkpoint records its config
        check_compatible(loaded.checkpoint, loaded.config)
    try:
        metrics = load_metrics(run_dir / METRICS_FILE)
    except (OSError, ValueError) as error:
        raise RunDirError(f"run dir {str(run_dir)!r} has no usable {METRICS_FILE}: "
                          f"{error}") from None
    _check_out_dir(out_dir, run_dir, force)
    out_dir.absolute().parent.mkdir(parents=True, exist_ok=True)
    built = Path(tempfile.mkdtemp(prefix=f".{out_dir.absolute().name}.export-",
                                  dir=out_dir.absolute().parent))
    try:
        built.chmod(0o755)  # mkdtemp makes it private; the policy dir is meant to be shared
        shutil.copyfile(run_dir / CONFIG_FILE, built / CONFIG_FILE)
        shutil.copyfile(run_dir / METRICS_FILE, built / METRICS_FILE)
        save_policy(built / POLICY_DIR, loaded.actor_params, export_meta(run_dir, loaded, metrics))
        _replace(out_dir, built)
    except BaseException:
        shutil.rmtree(built, ignore_errors=True)
        raise
    return out_dir
