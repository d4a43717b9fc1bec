"""Training curves and network-parameter statistics from a run's `metrics.csv`.

Every function is pure: it takes the metrics as columns (``name -> float64
array [num_rows]``, one row per chunk) and returns a matplotlib `Figure` drawn
on the Agg canvas, without touching pyplot's global state; `save_figure`
writes one to disk.
"""

from __future__ import annotations

import csv
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from uavdef_jax.training.metrics import MetricsLog

Metrics = Mapping[str, np.ndarray]

CURVE_COLUMNS = ("episodes", "wall_time_s", "return_mean", "success_rate")
GREEDY_COLUMN = "greedy_success_rate"  # optional: plotted with the training success
PARAMS_PREFIX = "params/"
TARGET_PREFIX = "target_"
STEP_COLUMN = "env_steps"


def metrics_columns(rows: Sequence[Mapping[str, Any]]) -> dict[str, np.ndarray]:
    """Rows of `metrics.csv` (strings or numbers) as columns of float64 [num_rows].

    Empty or missing cells (a chunk in which no episode ended) become NaN.
    Raises ValueError if there are no rows.
    """
    if not rows:
        raise ValueError("no metrics rows")
    names = list(rows[0])
    return {name: np.array([_number(row.get(name)) for row in rows], np.float64)
            for name in names}


def _number(cell: Any) -> float:
    return float("nan") if cell is None or cell == "" else float(cell)


def load_metrics(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a `metrics.csv` file (see `metrics_columns`).

    Raises FileNotFoundError if the file does not exist, ValueError if it is not CSV,
    has no rows, has a row with more cells than its header names, or a cell that is
    not a number.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"metrics file {str(path)!r} does not exist")
    try:
        rows = MetricsLog(path).rows()
    except csv.Error as error:
        raise ValueError(f"metrics file {str(path)!r} is not valid CSV: {error}") from None
    if not rows:
        raise ValueError(f"metrics file {str(path)!r} holds no rows")
    for number, row in enumerate(rows, start=2):
        if None in row:  # csv.DictReader files the cells beyond the header under None
            raise ValueError(f"metrics file {str(path)!r}: line {number} has "
                             f"{len(row) - 1 + len(row[None])} cells, more than the "
                             f"{len(row) - 1} columns of its header")
    return metrics_columns(rows)


def _require(metrics: Metrics, names: Sequence[str]) -> None:
    missing = [name for name in names if name not in metrics]
    if missing:
        raise ValueError(f"metrics lack the column(s) {missing}")


def _new_figure(rows: int, cols: int, size: tuple[float, float]):
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    return fig, fig.subplots(rows, cols, squeeze=False)


def plot_training_curves(metrics: Metrics, title: str = "") -> Figure:
    """Mean episode return and success rate per chunk, against episodes and wall-clock.

    Panels: return vs episodes, success vs episodes (top); the same against
    training wall time in seconds (bottom). Needs the columns `CURVE_COLUMNS`;
    the success panels also show `greedy_success_rate` when the run logged it.
    """
    _require(metrics, CURVE_COLUMNS)
    fig, axes = _new_figure(2, 2, (10.0, 7.0))
    xs = (("episodes", "episodes"), ("wall_time_s", "wall-clock training time (s)"))
    ys = (("return_mean", "mean team return per episode"), ("success_rate", "success rate"))
    for row, (x_name, x_label) in enumerate(xs):
        for col, (y_name, y_label) in enumerate(ys):
            ax = axes[row, col]
            ax.plot(metrics[x_name], metrics[y_name], marker=".", lw=1.2,
                    label="training (with exploration noise)")
            ax.set_xlabel(x_label)
            ax.set_ylabel(y_label)
            ax.grid(alpha=0.3)
            if y_name == "success_rate":
                ax.set_ylim(-0.02, 1.02)
                if GREEDY_COLUMN in metrics:
                    ax.plot(metrics[x_name], metrics[GREEDY_COLUMN], marker=".", lw=1.2,
                            label="greedy (no noise, fixed episodes)")
                    ax.legend(loc="lower right")
    fig.suptitle(f"{title}training curves (one point per chunk)")
    return fig


def _natural_key(text: str) -> list:
    """Sort key putting ``Dense_2`` before ``Dense_10``."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def parameter_columns(metrics: Metrics) -> dict[str, dict[str, dict[tuple[str, str, str], str]]]:
    """Index of the ``params/<network>/<layer>/<kernel|bias>/<mean|var>`` columns.

    Returns ``{eval network: {layer: {(eval or target, kernel or bias, mean or var):
    column}}}``; the target of network ``X`` is ``target_X``. Networks and
    layers keep the order of the columns (layers naturally sorted).
    """
    index: dict[str, dict[str, dict[tuple[str, str, str], str]]] = {}
    for column in metrics:
        parts = column.split("/")
        if not column.startswith(PARAMS_PREFIX) or len(parts) < 5:
            continue
        network, layer, kind, stat = parts[1], "/".join(parts[2:-2]), parts[-2], parts[-1]
        role = "target" if network.startswith(TARGET_PREFIX) else "eval"
        base = network.removeprefix(TARGET_PREFIX)
        index.setdefault(base, {}).setdefault(layer, {})[(role, kind, stat)] = column
    return {base: dict(sorted(layers.items(), key=lambda item: _natural_key(item[0])))
            for base, layers in index.items()}


def plot_parameter_stats(metrics: Metrics, title: str = "") -> Figure:
    """Mean and variance of every layer's kernel and bias, eval vs target network.

    One row per layer, two columns (mean, variance) per network (actor, critic),
    against env steps: solid lines the eval network, dashed its target, as in
    the paper's figures 13-18. Raises ValueError without `params/...` columns.
    """
    _require(metrics, (STEP_COLUMN,))
    index = parameter_columns(metrics)
    if not index:
        raise ValueError(f"metrics lack the {PARAMS_PREFIX}<network>/<layer>/... columns")
    num_rows = max(len(layers) for layers in index.values())
    fig, axes = _new_figure(num_rows, 2 * len(index), (4.0 * len(index) * 2, 2.2 * num_rows))
    steps = metrics[STEP_COLUMN]
    colors = {"kernel": "tab:blue", "bias": "tab:orange"}
    styles = {"eval": "-", "target": "--"}
    for net, (network, layers) in enumerate(index.items()):
        for stat_col, stat in enumerate(("mean", "var")):
            column = 2 * net + stat_col
            for row in range(num_rows):
                ax = axes[row, column]
                if row >= len(layers):
                    ax.set_axis_off()
                    continue
                layer = list(layers)[row]
                for (role, kind, this_stat), name in sorted(layers[layer].items()):
                    if this_stat == stat:
                        ax.plot(steps, metrics[name], styles.get(role, ":"),
                                color=colors.get(kind, "gray"), lw=1.2, label=f"{role} {kind}")
                ax.set_title(f"{network} {layer} {'variance' if stat == 'var' else stat}",
                             fontsize=9)
                ax.tick_params(labelsize=7)
                ax.grid(alpha=0.3)
                if row == len(layers) - 1:
                    ax.set_xlabel("env steps", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper right", ncols=4, fontsize=8)
    fig.suptitle(f"{title}network parameters: eval (solid) vs target (dashed)")
    return fig


def save_figure(fig: Figure, path: str | Path, dpi: int = 110) -> Path:
    """Write `fig` to `path` (format from the suffix), creating the parent directories."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
