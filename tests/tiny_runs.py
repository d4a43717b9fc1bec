"""The tiny `train.py` runs that the CLI and fault tests train, and how they read them."""

from __future__ import annotations

import csv
from pathlib import Path

from uavdef_jax.training.metrics import TIMING_COLUMNS

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "--config", str(ROOT / "configs" / "paper.yaml"), "--num-envs", "8", "--no-progress",
    "--set", "agent.actor_hidden=[32, 32]", "--set", "agent.critic_hidden=[32, 32]",
    "--set", "replay.capacity=8192", "--set", "replay.batch_size=32",
    "--set", "train.warmup_env_steps=160",
]


def tiny_args(run_dir, chunks=4, iterations_per_chunk=25, every=2, keep=None) -> list[str]:
    """`train.py` arguments of a tiny run into `run_dir`: `chunks` chunks of
    `iterations_per_chunk` iterations, a checkpoint every `every` chunks."""
    return TINY + [
        "--run-dir", str(run_dir), "--total-env-steps", str(8 * chunks * iterations_per_chunk),
        "--set", f"train.num_chunks={chunks}", "--set", f"train.checkpoint_every_chunks={every}",
    ] + ([] if keep is None else ["--set", f"train.keep_checkpoints={keep}"])


def metrics_rows(run_dir) -> list[dict[str, str]]:
    with (Path(run_dir) / "metrics.csv").open(newline="") as file:
        return list(csv.DictReader(file))


def learning_columns(rows) -> list[dict[str, str]]:
    """`rows` without the columns that time the machine (they differ between equal runs)."""
    return [{k: v for k, v in row.items() if k not in TIMING_COLUMNS} for row in rows]
