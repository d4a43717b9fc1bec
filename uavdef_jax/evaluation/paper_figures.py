"""Paper-style result figures of a multi-seed sweep, its policy and its swarm-size evaluation.

What `python -m uavdef_jax.experiments.figures` runs (its doc lists the files):
`make_figures` checks every input, then writes the learning curves of all
seeds, the first seed's layer statistics, the swarm-size figure of the sweep
eval, and trajectories and a GIF of the policy's greedy episodes.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax

from uavdef_jax.baselines import Policy
from uavdef_jax.checks import check_seed
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.evaluation.outputs import check_output_dir
from uavdef_jax.evaluation.policies import LoadedPolicy, load_policy_or_best
from uavdef_jax.evaluation.rollouts import ParametricPolicy, Trajectory, record_episode
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES
from uavdef_jax.files import write_text_atomically
from uavdef_jax.rundir import METRICS_FILE, seed_dirs
from uavdef_jax.viz import plot_trajectory
from uavdef_jax.viz.animation import animate_trajectory
from uavdef_jax.viz.curves import GREEDY_COLUMN, load_metrics, save_figure
from uavdef_jax.viz.results import (
    MetricsBySeed,
    plot_episode_reward,
    plot_layer_stats,
    plot_sample_efficiency,
    plot_success_rate,
    plot_swarm_size,
    time_to_threshold,
)

REQUIRED_COLUMNS = ("chunk", "env_steps", "episodes", "updates", "wall_time_s", "return_mean",
                    "success_rate", GREEDY_COLUMN)
NETWORKS = ("actor", "critic")
TRAJECTORY_SIZES = (5, 30)
GIF_UAVS = 5
THRESHOLDS = (0.95, 0.99)
SEARCH_KEYS = 50  # episodes tried per figure to find one the policy wins


def load_sweep_metrics(sweep: Path) -> MetricsBySeed:
    """Every seed's `metrics.csv` as columns (float64 [num_chunks]), by seed.

    Raises RunDirError if `sweep` holds no seed dirs, ValueError naming the seed
    when a file is missing, unreadable, empty or lacks one of `REQUIRED_COLUMNS`.
    """
    result = {}
    for seed, run_dir in seed_dirs(sweep).items():
        path = run_dir / METRICS_FILE
        try:
            metrics = load_metrics(path)
        except (OSError, ValueError) as error:
            raise ValueError(f"cannot read the metrics of seed {seed} ({str(path)!r}): "
                             f"{error}") from None
        missing = [name for name in REQUIRED_COLUMNS if name not in metrics]
        if missing:
            raise ValueError(f"metrics of seed {seed} ({str(path)!r}) lack the column(s) "
                             f"{missing}")
        result[seed] = metrics
    return result


def load_sweep_eval(path: Path) -> dict[str, Any] | None:
    """The parsed swarm-size evaluation, or None if `path` does not exist.

    Raises ValueError if the file is not JSON or has no `sizes` object.
    """
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"cannot read the sweep eval {str(path)!r}: {error}") from None
    if not isinstance(data, dict) or not isinstance(data.get("sizes"), dict):
        raise ValueError(f"sweep eval {str(path)!r} has no 'sizes' object")
    return data


def find_episode(env: UAVDefenseEnv, policy: Policy | ParametricPolicy, params: EnvParams,
                 key: jax.Array, guidance: str, num_keys: int = SEARCH_KEYS,
                 policy_params: Any = None) -> Trajectory:
    """The first of `num_keys` episodes (keys ``fold_in(key, i)``) that `policy` wins.

    The enemy's guidance law is fixed to `guidance` (a name of `GUIDANCE_NAMES`)
    through `collision_course_prob`; without a win, the first episode.
    `policy_params` as in `record_episode` (None for a baseline).
    """
    if guidance not in GUIDANCE_NAMES:
        raise ValueError(f"unknown guidance {guidance!r}; choose from {GUIDANCE_NAMES}")
    if num_keys < 1:
        raise ValueError(f"num_keys={num_keys} must be >= 1")
    params = params.replace(collision_course_prob=float(GUIDANCE_NAMES.index(guidance)))
    first = None
    for i in range(num_keys):
        trajectory = record_episode(env, policy, params, jax.random.fold_in(key, i),
                                    policy_params)
        if trajectory.outcome == ENEMY_DESTROYED:
            return trajectory
        if first is None:
            first = trajectory
    return first


def threshold_table(metrics_by_seed: MetricsBySeed,
                    thresholds: Sequence[float] = THRESHOLDS) -> str:
    """Markdown table of `time_to_threshold` per seed and threshold ("never" if not reached)."""
    lines = ["| greedy success >= | seed | chunk | wall-clock (s) | episodes | updates |",
             "|---|---|---|---|---|---|"]
    for threshold in thresholds:
        for seed, row in time_to_threshold(metrics_by_seed, threshold).items():
            if row["chunk"] is None:
                cells = ["never"] * 4
            else:
                cells = [str(row["chunk"]), f"{row['wall_time_s']:.0f}", str(row["episodes"]),
                         str(row["updates"])]
            lines.append(f"| {threshold:.0%} | {seed} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _learning_figures(metrics_by_seed: MetricsBySeed, out: Path) -> list[Path]:
    first_seed, first = next(iter(metrics_by_seed.items()))
    paths = [save_figure(plot(metrics_by_seed), out / name) for plot, name in (
        (plot_episode_reward, "episode_reward.png"), (plot_success_rate, "success_rate.png"),
        (plot_sample_efficiency, "sample_efficiency.png"))]
    paths += [save_figure(plot_layer_stats(first, network, title=f"seed {first_seed}: "),
                          out / f"layer_stats_{network}.png") for network in NETWORKS]
    table = out / "time_to_threshold.md"
    write_text_atomically(table, threshold_table(metrics_by_seed))
    return [*paths, table]


def _policy_figures(loaded: LoadedPolicy, key: jax.Array, search_keys: int,
                    out: Path) -> list[Path]:
    env = UAVDefenseEnv()
    paths = []
    for num_uavs in TRAJECTORY_SIZES:
        params = loaded.config.env.make_params(num_uavs)
        for guidance in GUIDANCE_NAMES:
            trajectory = find_episode(env, loaded.greedy, params, key, guidance, search_keys,
                                      loaded.actor_params)
            paths.append(plot_trajectory(trajectory, out / f"trajectory_{num_uavs}uav_"
                                         f"{guidance}.png", title=f"{num_uavs} UAVs: "))
            if num_uavs == GIF_UAVS and guidance == GUIDANCE_NAMES[0]:
                paths.append(animate_trajectory(trajectory, out / f"episode_{num_uavs}uav.gif",
                                                title=f"{num_uavs} UAVs, "))
    return paths


def make_figures(sweep: Path, policy_dir: Path, sweep_eval: Path, out: Path,
                 episode_seed: int = 0, search_keys: int = SEARCH_KEYS,
                 note: Callable[[str], None] = print) -> list[Path]:
    """Check every input, then write all figures to `out`; returns the paths written.

    `policy_dir` is a policy dir (`uavdef_jax.export`) or a run dir (its best
    policy, `best_policy/`). Each trajectory is the first win among
    `search_keys` episodes (`find_episode`). In `out` only the files of the
    figures command's doc are written (replacing files of those names); `out`
    must not be a file, a policy dir or inside one, or inside a run's
    checkpoints/ or best_policy/ (`check_output_dir`).

    A missing `sweep_eval` file skips `swarm_size.png` and calls `note` with
    the reason. Raises ValueError, RunDirError, ConfigError or CheckpointError
    on a missing or invalid input (`episode_seed` outside [0, 2**32) too) or a
    refused `out`, before any figure is written, and OSError for a path the OS refuses
    (a name too long).
    """
    check_seed(episode_seed, "episode_seed")
    check_output_dir(out, "figures")
    metrics_by_seed = load_sweep_metrics(sweep)
    evaluation = load_sweep_eval(sweep_eval)
    swarm_figure = None if evaluation is None else plot_swarm_size(evaluation)
    loaded = load_policy_or_best(policy_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = _learning_figures(metrics_by_seed, out)
    if swarm_figure is None:
        note(f"swarm_size.png skipped: no sweep eval at {str(sweep_eval)!r}")
    else:
        paths.append(save_figure(swarm_figure, out / "swarm_size.png"))
    return paths + _policy_figures(loaded, jax.random.key(episode_seed), search_keys, out)
