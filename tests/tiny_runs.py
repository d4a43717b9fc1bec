"""The canonical tiny `train.py` runs that the tests share, and how they read them.

Most of the suite's time is XLA compiling, so the training tests use one canonical
tiny computation (`tiny_args`: 4 chunks of 25 iterations of 8 envs, small networks,
and the learner options whose state must survive a checkpoint: the n-step window,
AR(1) noise, the histogram critic, LayerNorm). Its chunk program compiles once per
process (`uavdef_jax.training.runner.chunk_runner` caches it) and once per pytest
run (the shared persistent compilation cache, conftest.py).

Finished runs of it are trained once per pytest run, by whichever test process
asks first (`shared_run`), into a dir that every worker of the run shares; a
test that changes a run works on a copy (`copy_run`).
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import io
import os
import shutil
from pathlib import Path

from uavdef_jax.training.metrics import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
SHARED_RUNS_VARIABLE = "UAVDEF_TEST_SHARED_RUNS"
TINY = [
    "--config", str(ROOT / "configs" / "paper.yaml"), "--num-envs", "8", "--no-progress",
    "--set", "agent.actor_hidden=[32,32]", "--set", "agent.critic_hidden=[32,32]",
    "--set", "replay.capacity=8192", "--set", "replay.batch_size=32",
    "--set", "train.warmup_env_steps=160", "--set", "train.greedy_eval_episodes=16",
    # Learner state beyond networks and buffer, so that every resume test covers it.
    "--set", "agent.n_step=3", "--set", "agent.critic_bins=11",
    "--set", "agent.noise_correlation=0.8", "--set", "agent.critic_output=linear",
    "--set", "agent.critic_layer_norm=true", "--set", "agent.noise_final_fraction=0.5",
    "--set", "agent.noise_sigma_min=0.1",
]
CHUNKS, ITERATIONS_PER_CHUNK = 4, 25
# The finished runs of the canonical computation that tests share: name -> extra arguments.
SHARED_RUNS = {"single": [], "seeds": ["--seeds", "0", "1"]}


def tiny_args(run_dir, chunks=CHUNKS, iterations_per_chunk=ITERATIONS_PER_CHUNK, every=2,
              keep=None) -> list[str]:
    """`train.py` arguments of a tiny run into `run_dir`: `chunks` chunks of
    `iterations_per_chunk` iterations, a checkpoint every `every` chunks (the defaults:
    the canonical computation, compiled once)."""
    return TINY + [
        "--run-dir", str(run_dir), "--total-env-steps", str(8 * chunks * iterations_per_chunk),
        "--set", f"train.num_chunks={chunks}", "--set", f"train.checkpoint_every_chunks={every}",
    ] + ([] if keep is None else ["--set", f"train.keep_checkpoints={keep}"])


def canonical_overrides() -> list[str]:
    """The canonical computation as overrides of its config file (`TINY`'s), without
    its total env steps (8 envs x `CHUNKS` x `ITERATIONS_PER_CHUNK`)."""
    num_envs = TINY[TINY.index("--num-envs") + 1]
    return [value for flag, value in zip(TINY, TINY[1:], strict=False) if flag == "--set"] + [
        f"train.num_envs={num_envs}", f"train.num_chunks={CHUNKS}",
        "train.checkpoint_every_chunks=2"]


def shared_run(name: str) -> Path:
    """The finished canonical run `name` of `SHARED_RUNS` (checkpoints 2 and 4, a best
    policy), trained once per pytest run. Read it, never change it: `copy_run` first."""
    import train

    root = Path(os.environ[SHARED_RUNS_VARIABLE])
    run_dir, done = root / name, root / f"{name}.done"
    with (root / f"{name}.lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # another worker may be training it
        if not done.exists():
            shutil.rmtree(run_dir, ignore_errors=True)
            with contextlib.redirect_stderr(io.StringIO()):
                assert train.main(tiny_args(run_dir) + SHARED_RUNS[name]) == 0
            done.touch()
    return run_dir


def copy_run(run_dir: Path, destination: Path) -> Path:
    """A copy of `run_dir` at `destination`, for a test to change."""
    return Path(shutil.copytree(run_dir, destination))


def metrics_rows(run_dir) -> list[dict[str, str]]:
    with (Path(run_dir) / "metrics.csv").open(newline="") as file:
        return list(csv.DictReader(file))


def learning_columns(rows) -> list[dict[str, str]]:
    """`rows` without the columns that time the machine (they differ between equal runs)."""
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]
