"""Progress callbacks: where the runner's metrics rows go after each chunk.

A callback is `progress_fn(chunk, rows)`, as Brax's `train(..., progress_fn)`:
`chunk` is the number (from 1) of the chunk just run and `rows` holds one
metrics row (`name -> number`, the columns of `metrics.csv`) per member of the
program, in the members' order. The runner's own writers (metrics.csv,
TensorBoard, the progress bar) are such callbacks, joined by `compose_progress`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from uavdef_jax.training.metrics import MetricsLog

Rows = Sequence[dict[str, Any]]
ProgressFn = Callable[[int, Rows], None]


def compose_progress(*callbacks: ProgressFn) -> ProgressFn:
    """One callback that calls `callbacks` in turn with the same chunk and rows."""

    def progress_fn(chunk: int, rows: Rows) -> None:
        for callback in callbacks:
            callback(chunk, rows)

    return progress_fn


def metrics_csv_progress(logs: Sequence[MetricsLog]) -> ProgressFn:
    """Append member i's row to `logs[i]` (its run's metrics.csv)."""

    def progress_fn(chunk: int, rows: Rows) -> None:
        for log, row in zip(logs, rows, strict=True):
            log.append(row)

    return progress_fn


def tensorboard_progress(writers: Sequence[Any]) -> ProgressFn:
    """Every column of member i's row as a scalar of `writers[i]` (a tensorboardX
    `SummaryWriter`), at the row's `env_steps`."""

    def progress_fn(chunk: int, rows: Rows) -> None:
        for writer, row in zip(writers, rows, strict=True):
            for name, value in row.items():
                writer.add_scalar(name, value, row["env_steps"])

    return progress_fn


def progress_bar_progress(bar: Any) -> ProgressFn:
    """Move `bar` (a tqdm bar counting env steps) to the rows' `env_steps` and show the
    members' total episodes and their mean success, greedy success and return."""

    def progress_fn(chunk: int, rows: Rows) -> None:
        bar.update(rows[0]["env_steps"] - bar.n)
        bar.set_postfix(episodes=sum(row["episodes"] for row in rows),
                        success=f"{np.mean([row['success_rate'] for row in rows]):.3f}",
                        greedy=f"{np.mean([row['greedy_success_rate'] for row in rows]):.3f}",
                        ret=f"{np.mean([row['return_mean'] for row in rows]):.1f}",
                        refresh=False)

    return progress_fn


def no_progress(chunk: int, rows: Rows) -> None:
    """The callback that reports nothing."""
