"""Result figures of a multi-seed sweep: learning curves across seeds, swarm-size scaling.

Every function is pure: it takes metrics already loaded (``seed -> columns``,
each column a float64 array [num_chunks] as `uavdef_jax.viz.curves.load_metrics`
returns) or a parsed `sweep_eval.json`, and returns a matplotlib `Figure` on
the Agg canvas; `uavdef_jax.viz.curves.save_figure` writes one to disk.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from uavdef_jax.viz.curves import (
    GREEDY_COLUMN,
    PARAMS_PREFIX,
    TARGET_PREFIX,
    Metrics,
    _new_figure,
    parameter_columns,
)

MetricsBySeed = Mapping[int, Metrics]

EPISODES = "episodes"
UPDATES = "updates"
WALL_TIME = "wall_time_s"
ENV_STEPS = "env_steps"
RETURN = "return_mean"
SUCCESS = "success_rate"  # metrics column (training success), key of `summarize_outcomes`
CRASHES = "crashed_uavs_per_episode"  # key of a `summarize_outcomes` dict
PAPER_EPISODES = 1250  # the paper trains five UAVs for 1250 episodes (Sec. 5)
SUCCESS_LINES = (0.95, 0.99)
LEARNER_COLORS = ("tab:red", "tab:blue", "tab:purple", "tab:olive", "tab:cyan", "tab:brown")
BASELINE_COLORS = {"intercept": "tab:green", "pursuit": "tab:orange", "random": "tab:gray"}


def _series(metrics: Metrics, x: str, y: str) -> tuple[np.ndarray, np.ndarray]:
    """The finite (x, y) points of two columns; ValueError naming a missing column."""
    missing = [name for name in (x, y) if name not in metrics]
    if missing:
        raise ValueError(f"metrics lack the column(s) {missing}")
    xs, ys = np.asarray(metrics[x], np.float64), np.asarray(metrics[y], np.float64)
    keep = np.isfinite(xs) & np.isfinite(ys)
    return xs[keep], ys[keep]


def seed_band(metrics_by_seed: MetricsBySeed, x: str, y: str,
              num_points: int = 200) -> tuple[np.ndarray, ...]:
    """Mean, min and max of column `y` across seeds on a common grid of column `x`.

    Each seed's finite points are linearly interpolated onto `num_points` values
    of `x` spanning the range every seed covers (seeds without a finite point
    are left out); `x` must not decrease along the rows, as the cumulative
    counters `episodes`, `updates` and `wall_time_s` do. Returns ``(grid, mean,
    low, high)``, each float64 [num_points], or four empty arrays when no seed
    has a point or the seeds' ranges do not overlap.
    """
    series = [s for s in (_series(m, x, y) for m in metrics_by_seed.values()) if s[0].size]
    if not series:
        return tuple(np.empty(0) for _ in range(4))
    start, stop = max(xs[0] for xs, _ in series), min(xs[-1] for xs, _ in series)
    if start > stop:
        return tuple(np.empty(0) for _ in range(4))
    grid = np.linspace(start, stop, num_points)
    values = np.stack([np.interp(grid, xs, ys) for xs, ys in series])
    return grid, values.mean(axis=0), values.min(axis=0), values.max(axis=0)


def _band(ax: Axes, metrics_by_seed: MetricsBySeed, x: str, y: str, label: str,
          color: str) -> bool:
    """Draw the mean line and min-max band of `seed_band`; False if there was nothing."""
    grid, mean, low, high = seed_band(metrics_by_seed, x, y)
    if not grid.size:
        return False
    ax.plot(grid, mean, color=color, lw=2.0,
            label=f"{label}: mean across seeds")
    ax.fill_between(grid, low, high, color=color, alpha=0.2, lw=0, label=f"{label}: min-max")
    return True


def _paper_mark(ax: Axes) -> None:
    ax.axvline(PAPER_EPISODES, color="black", ls=":", lw=1.2,
               label=f"paper: {PAPER_EPISODES} episodes")


def _success_axis(ax: Axes, x_label: str) -> None:
    ax.set_xlabel(x_label)
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)


def plot_episode_reward(metrics_by_seed: MetricsBySeed) -> Figure:
    """Mean training episode return vs training episodes (paper Fig. 20).

    Thin lines: each seed's `return_mean` per chunk (with exploration noise);
    thick line: their mean across seeds (`seed_band`). Needs the columns
    `episodes` and `return_mean`.
    """
    fig, axes = _new_figure(1, 1, (7.0, 4.5))
    ax = axes[0, 0]
    for seed, metrics in metrics_by_seed.items():
        ax.plot(*_series(metrics, EPISODES, RETURN), lw=0.8, alpha=0.6, label=f"seed {seed}")
    grid, mean, _, _ = seed_band(metrics_by_seed, EPISODES, RETURN)
    ax.plot(grid, mean, color="black", lw=2.2, label="mean across seeds")
    ax.set_xlabel("training episodes")
    ax.set_ylabel("mean team return per episode")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle("episode reward during training (one point per chunk)")
    return fig


def plot_success_rate(metrics_by_seed: MetricsBySeed) -> Figure:
    """Training and greedy success rate vs training episodes (paper Fig. 21).

    Mean across seeds with the min-max band: training success (with exploration
    noise, the episodes that ended in each chunk) and greedy success (no noise,
    fixed episodes; drawn when logged). A vertical line marks the paper's 1250
    training episodes.
    """
    fig, axes = _new_figure(1, 1, (7.0, 4.5))
    ax = axes[0, 0]
    _band(ax, metrics_by_seed, EPISODES, SUCCESS, "training (with noise)", "tab:blue")
    _band(ax, metrics_by_seed, EPISODES, GREEDY_COLUMN, "greedy (no noise)", "tab:red")
    _paper_mark(ax)
    _success_axis(ax, "training episodes")
    ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("task success rate during training")
    return fig


def plot_sample_efficiency(metrics_by_seed: MetricsBySeed) -> Figure:
    """Greedy success vs training episodes (left) and vs gradient updates (right).

    Mean across seeds with the min-max band, horizontal lines at 95% and 99%
    success, the paper's 1250 episodes marked on the left. Needs the columns
    `episodes`, `updates` and `greedy_success_rate`.
    """
    fig, axes = _new_figure(1, 2, (11.0, 4.5))
    for ax, x, label in ((axes[0, 0], EPISODES, "training episodes (all env slots)"),
                         (axes[0, 1], UPDATES, "gradient updates")):
        if not _band(ax, metrics_by_seed, x, GREEDY_COLUMN, "greedy success", "tab:red"):
            ax.text(0.5, 0.5, "no greedy evaluation logged", ha="center",
                    transform=ax.transAxes)
        for level in SUCCESS_LINES:
            ax.axhline(level, color="gray", ls="--", lw=0.9)
            ax.annotate(f"{level:.0%}", (1.0, level), xycoords=("axes fraction", "data"),
                        xytext=(2, 0), textcoords="offset points", va="center", fontsize=8)
        if x == EPISODES:
            _paper_mark(ax)
        _success_axis(ax, label)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("sample efficiency: greedy success (no noise, fixed episodes)")
    return fig


def time_to_threshold(metrics_by_seed: MetricsBySeed, threshold: float,
                      columns: Sequence[str] = ("chunk", WALL_TIME, EPISODES, UPDATES),
                      ) -> dict[int, dict[str, float | None]]:
    """Per seed, when the greedy success rate first reached `threshold` (>=).

    Returns ``{seed: {column: value}}`` for each of `columns` (by default "chunk",
    "wall_time_s" (float, s), "episodes", "updates"; "env_steps" may be asked too),
    ints but the wall time, read from the first chunk whose `greedy_success_rate` is
    >= `threshold` (chunks without a greedy evaluation are skipped); every value is
    None for a seed that never reached it. Raises ValueError on a missing column.
    """
    kinds = {WALL_TIME: float}
    result = {}
    for seed, metrics in metrics_by_seed.items():
        missing = [name for name in (*columns, GREEDY_COLUMN) if name not in metrics]
        if missing:
            raise ValueError(f"metrics of seed {seed} lack the column(s) {missing}")
        greedy = np.asarray(metrics[GREEDY_COLUMN], np.float64)
        hits = np.flatnonzero(np.nan_to_num(greedy, nan=-np.inf) >= threshold)
        result[seed] = {name: kinds.get(name, int)(metrics[name][hits[0]]) if hits.size
                        else None for name in columns}
    return result


def plot_learner_comparison(runs: Mapping[str, MetricsBySeed]) -> Figure:
    """Greedy success vs env steps (left) and vs wall-clock seconds of training (right),
    one band per learner (`runs`: learner name -> seed -> metrics columns).

    Each learner's mean across seeds with its min-max band (`seed_band`), lines at 95%
    and 99%. Needs the columns `env_steps`, `wall_time_s` and `greedy_success_rate`.
    """
    fig, axes = _new_figure(1, 2, (11.0, 4.5))
    for ax, x, label in ((axes[0, 0], ENV_STEPS, "env steps (all env slots)"),
                         (axes[0, 1], WALL_TIME, "wall-clock seconds of training")):
        for (name, by_seed), color in zip(runs.items(), itertools.cycle(LEARNER_COLORS)):
            _band(ax, by_seed, x, GREEDY_COLUMN, f"{name} ({len(by_seed)} seed(s))", color)
        for level in SUCCESS_LINES:
            ax.axhline(level, color="gray", ls="--", lw=0.9)
        _success_axis(ax, label)
        ax.legend(loc="lower right", fontsize=8)
    fig.suptitle("learners on the same task: greedy success on the run's fixed episodes")
    return fig


def plot_layer_stats(metrics: Metrics, network: str, title: str = "") -> Figure:
    """Mean and variance of each layer's kernel and bias of `network` (paper Figs. 13-18).

    One row per layer; columns kernel mean, kernel variance, bias mean, bias
    variance, against training episodes; the eval network solid, its target
    (`target_<network>`) dashed. Raises ValueError when the metrics hold no
    ``params/<network>/...`` column or lack `episodes`.
    """
    layers = parameter_columns(metrics).get(network)
    if not layers:
        raise ValueError(f"metrics hold no {PARAMS_PREFIX}{network}/... columns")
    if EPISODES not in metrics:
        raise ValueError(f"metrics lack the column {EPISODES!r}")
    panels = [(kind, stat) for kind in ("kernel", "bias") for stat in ("mean", "var")]
    fig, axes = _new_figure(len(layers), len(panels), (14.0, 1.9 * len(layers) + 1.0))
    roles = {"eval": ("-", "tab:blue"), "target": ("--", "tab:orange")}
    for row, (layer, columns) in enumerate(layers.items()):
        for col, (kind, stat) in enumerate(panels):
            ax = axes[row, col]
            for role, (style, color) in roles.items():
                name = columns.get((role, kind, stat))
                if name is not None:
                    ax.plot(metrics[EPISODES], metrics[name], style, color=color, lw=1.2,
                            label=f"{role} network")
            ax.set_title(f"{layer} {kind} {'variance' if stat == 'var' else stat}",
                         fontsize=9)
            ax.ticklabel_format(axis="y", useOffset=False, scilimits=(-3, 3))
            ax.tick_params(labelsize=7)
            ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("training episodes", fontsize=8)
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncols=2, fontsize=8)
    fig.suptitle(f"{title}{network} parameters: eval (solid) vs {TARGET_PREFIX}{network} "
                 f"(dashed)")
    return fig


def _by_size(sweep_eval: Mapping[str, Any], section: str) -> list[tuple[int, Mapping]]:
    """The entries of `sweep_eval[section]` (swarm size -> mapping), by increasing size."""
    try:
        entries = sorted((int(n), dict(entry)) for n, entry in sweep_eval[section].items())
    except (KeyError, AttributeError, TypeError, ValueError) as error:
        raise ValueError(f"sweep eval lacks a {section!r} mapping of swarm size -> results "
                         f"({error!r})") from None
    return entries


def _field(entry: Mapping[str, Any], size: int, *keys: str) -> Any:
    value = entry
    try:
        for key in keys:
            value = value[key]
    except (KeyError, TypeError):
        raise ValueError(f"sweep eval entry of size {size} lacks {'/'.join(keys)}") from None
    return value


def _nan(value: Any) -> float:
    return float("nan") if value is None else float(value)


def _learned_panel(ax: Axes, sizes: Sequence[tuple[int, Mapping]], metric: str) -> None:
    ns = np.array([n for n, _ in sizes], np.float64)
    for i, (n, entry) in enumerate(sizes):
        per_seed = [_nan(_field(s, n, metric)) for s in _field(entry, n, "seeds").values()]
        jitter = np.linspace(-0.15, 0.15, len(per_seed)) if len(per_seed) > 1 else [0.0]
        ax.plot(n + np.asarray(jitter), per_seed, "o", color="tab:blue", ms=3.5, alpha=0.5,
                label="learned: each seed" if i == 0 else None)
    if metric == SUCCESS:
        mean = np.array([_nan(_field(e, n, "mean_success")) for n, e in sizes])
        ci = np.array([[_nan(v) for v in _field(e, n, "t_ci95")] for n, e in sizes])
        error = np.abs(np.stack([mean - ci[:, 0], ci[:, 1] - mean]))
        ax.errorbar(ns, mean, yerr=error, color="tab:blue", lw=2, marker="s", capsize=4,
                    label="learned: mean of seeds (t 95% CI)")
    else:
        pooled = [_nan(_field(e, n, "pooled", metric)) for n, e in sizes]
        ax.plot(ns, pooled, color="tab:blue", lw=2, marker="s", label="learned: pooled over seeds")


def _baseline_panel(ax: Axes, sweep_eval: Mapping[str, Any], metric: str) -> None:
    by_name: dict[str, list[tuple[int, float]]] = {}
    for n, entry in _by_size(sweep_eval, "baselines") if "baselines" in sweep_eval else []:
        for name, summary in entry.items():
            by_name.setdefault(name, []).append((n, _nan(_field(summary, n, metric))))
    for name, points in by_name.items():
        ns, values = np.array(points).T
        ax.plot(ns, values, marker="^", ls="--", lw=1.2,
                color=BASELINE_COLORS.get(name, "tab:purple"), label=name)


def plot_swarm_size(sweep_eval: Mapping[str, Any]) -> Figure:
    """Success rate (left) and crashed UAVs per episode (right) vs swarm size.

    From a parsed `sweep_eval.json`: the learned policy's mean success across
    seeds with its t 95% interval as error bars and each seed's success as a
    point; on the right the pooled and per-seed mean number of UAVs that left
    the field per episode; the baselines (intercept, pursuit, random) where
    present. Raises ValueError when a required field is missing.
    """
    sizes = _by_size(sweep_eval, "sizes")
    if not sizes:
        raise ValueError("sweep eval holds no swarm size")
    fig, axes = _new_figure(1, 2, (11.0, 4.5))
    panels = ((SUCCESS, "success rate"),
              (CRASHES, "crashed UAVs per episode"))
    for ax, (metric, label) in zip(axes[0], panels, strict=True):
        _learned_panel(ax, sizes, metric)
        _baseline_panel(ax, sweep_eval, metric)
        ax.set_xlabel("swarm size (UAVs)")
        ax.set_ylabel(label)
        ax.set_xticks([n for n, _ in sizes])
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    axes[0, 0].set_ylim(-0.02, 1.02)
    counts = sorted({str(entry.get("episodes", "?")) for _, entry in sizes})
    episodes = "/".join(counts) if counts else "?"
    fig.suptitle(f"greedy policy vs swarm size ({episodes} episodes per seed and size, "
                 f"checkpoint {sweep_eval.get('checkpoint', '?')})")
    return fig


def plot_sweep_summary(rows: Sequence[Mapping[str, Any]],
                       heuristic: Mapping[str, Any] | None = None) -> Figure:
    """Every variant of a sweep, best first: mean greedy success over seeds (bar), its t 95%
    interval (error bar) and each seed (points); the intercept heuristic on the same
    episodes as a dashed line when given.

    `rows` are `uavdef_jax.experiments.sweep.summarize_sweep`'s, ranked.
    """
    if not rows:
        raise ValueError("the sweep summary holds no variant")
    fig, axes = _new_figure(1, 1, (8.0, 1.2 + 0.4 * len(rows)))
    ax = axes[0, 0]
    positions = np.arange(len(rows))[::-1]
    means = np.array([row["mean_success"] for row in rows])
    low = means - np.array([row["t_low"] for row in rows])
    high = np.array([row["t_high"] for row in rows]) - means
    ax.barh(positions, means, xerr=np.nan_to_num([low, high]), color="tab:blue", alpha=0.6,
            capsize=3)
    lowest = float(np.min(means))
    for position, row in zip(positions, rows, strict=True):
        seeds = [float(v) for v in str(row["per_seed"]).split()]
        ax.plot(seeds, [position] * len(seeds), "k.", ms=4)
        lowest = min([lowest, *seeds])
    if heuristic is not None:
        ax.axvline(heuristic[SUCCESS], color=BASELINE_COLORS["intercept"], ls="--",
                   label=f"intercept {heuristic[SUCCESS]:.1%}")
        ax.legend(fontsize=8, loc="lower left")
    ax.set_yticks(positions, [row["variant"] for row in rows], fontsize=8)
    ax.set_xlabel("greedy success rate (mean over seeds, t 95% interval)")
    ax.set_xlim(max(0.0, lowest - 0.05), 1.0)
    ax.grid(alpha=0.3, axis="x")
    episodes = rows[0].get("episodes_per_seed", "?")
    fig.suptitle(f"sweep summary ({episodes} episodes per seed)")
    return fig


MAX_LINEAGE_COLUMNS = 4  # populations drawn side by side in `plot_pbt_lineage`


def _lineage_panel(ax: Axes, rows: Sequence[Mapping[str, Any]]) -> Any:
    """One population's members (y) over env steps (x): a point per member and step
    coloured by its score, a line from each replaced member's parent at the step before."""
    steps = sorted({row[ENV_STEPS] for row in rows})
    previous = dict(zip(steps[1:], steps[:-1], strict=True))
    for row in rows:
        if row["replaced"]:
            ax.plot([previous[row[ENV_STEPS]], row[ENV_STEPS]], [row["parent"], row["member"]],
                    color="tab:gray", lw=0.8)
    scored = [row for row in rows if np.isfinite(row["score"])]
    points = ax.scatter([row[ENV_STEPS] for row in scored], [row["member"] for row in scored],
                        c=[row["score"] for row in scored], cmap="viridis", vmin=0.0, vmax=1.0,
                        s=18, zorder=3)
    ax.set_ylabel("member", fontsize=8)
    ax.grid(alpha=0.3)
    return points


def _field_panel(ax: Axes, rows: Sequence[Mapping[str, Any]], field: str) -> None:
    """Every member's value of `field` after each step, as steps over env steps."""
    for member in sorted({row["member"] for row in rows}):
        own = sorted((row for row in rows if row["member"] == member),
                     key=lambda row: row[ENV_STEPS])
        ax.step([row[ENV_STEPS] for row in own], [row[field] for row in own], where="post",
                lw=1.0)
    values = np.array([row[field] for row in rows], np.float64)
    if values.min() > 0 and values.max() / values.min() > 20:
        ax.set_yscale("log")
    ax.set_ylabel(field, fontsize=8)
    ax.grid(alpha=0.3)


def plot_pbt_lineage(rows: Sequence[Mapping[str, Any]], fields: Sequence[str]) -> Figure:
    """Population-based training (the rows of pbt.csv): per population (a column, the
    first `MAX_LINEAGE_COLUMNS`) its lineage, each member's greedy score at every
    exploit step and who copied whom, then one panel per moved field of every
    member's value over env steps."""
    if not rows:
        raise ValueError("the lineage holds no row")
    populations = sorted({row["population"] for row in rows})[:MAX_LINEAGE_COLUMNS]
    fig, axes = _new_figure(1 + len(fields), len(populations),
                            (max(6.5, 4.5 * len(populations)), 2.4 * (1 + len(fields))))
    points = None
    for col, population in enumerate(populations):
        own = [row for row in rows if row["population"] == population]
        points = _lineage_panel(axes[0, col], own)
        axes[0, col].set_title(f"population of seed {population}", fontsize=9)
        for row, field in enumerate(fields, start=1):
            _field_panel(axes[row, col], own, field)
        axes[-1, col].set_xlabel("env steps (per member)", fontsize=8)
    fig.colorbar(points, ax=axes[0, :].tolist(), label="greedy success (selection)")
    fig.suptitle("PBT: who copied whom, scores and hyperparameters")
    return fig
