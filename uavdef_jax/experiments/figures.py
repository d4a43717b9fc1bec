"""Paper-style result figures of a multi-seed sweep, its policy and its swarm-size evaluation.

    python -m uavdef_jax.experiments.figures --sweep runs/default-seeds \
        --policy runs/default-seeds/seed_0
        [--sweep-eval runs/default-seeds/sweep_eval.json] [--out docs/figures]
        [--episode-seed 0] [--search-keys 50]

`--sweep` holds one run dir per seed (`seed_<s>/metrics.csv`); `--policy` is a
policy dir written by `uavdef_jax.export` or a run dir (its best policy,
`best_policy/`), whose greedy episodes are recorded. Writes to `--out`:
`episode_reward.png` (paper Fig. 20), `success_rate.png` (Fig. 21),
`sample_efficiency.png`, `layer_stats_<actor|critic>.png` (Figs. 13-18, first
seed), `trajectory_<5|30>uav_<pure_pursuit|collision_course>.png` (Figs.
22-23), `swarm_size.png` (from the sweep eval JSON; skipped with a note when
that file does not exist), `episode_5uav.gif` and `time_to_threshold.md`
(when each seed's greedy success first reached 95% and 99%). Exits with code
2 and the reason on stderr on missing or invalid inputs.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax

from uavdef_jax.baselines import Policy
from uavdef_jax.config import Config, ConfigError
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.evaluate import greedy_policy, is_policy_dir, load_policy, load_run_policy
from uavdef_jax.evaluation import Trajectory, record_episode
from uavdef_jax.evaluation.report import positive_int
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES
from uavdef_jax.training.checkpoint import BEST, CheckpointError
from uavdef_jax.training.runner import METRICS_FILE, RunDirError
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

SEED_PREFIX = "seed_"
SWEEP_EVAL_FILE = "sweep_eval.json"
REQUIRED_COLUMNS = ("chunk", "env_steps", "episodes", "updates", "wall_time_s", "return_mean",
                    "success_rate", GREEDY_COLUMN)
NETWORKS = ("actor", "critic")
TRAJECTORY_SIZES = (5, 30)
GIF_UAVS = 5
THRESHOLDS = (0.95, 0.99)
SEARCH_KEYS = 50  # episodes tried per figure to find one the policy wins


def seed_dirs(sweep: Path) -> dict[int, Path]:
    """The `seed_<s>` run dirs of a sweep, by seed in increasing order.

    Raises ValueError if `sweep` is not a dir or holds no `seed_<integer>` dir.
    """
    if not sweep.is_dir():
        raise ValueError(f"sweep dir {str(sweep)!r} does not exist")
    dirs = {int(path.name.removeprefix(SEED_PREFIX)): path
            for path in sweep.glob(f"{SEED_PREFIX}*")
            if path.is_dir() and path.name.removeprefix(SEED_PREFIX).isdigit()}
    if not dirs:
        raise ValueError(f"sweep dir {str(sweep)!r} holds no {SEED_PREFIX}<seed> run dirs")
    return dict(sorted(dirs.items()))


def load_sweep_metrics(sweep: Path) -> MetricsBySeed:
    """Every seed's `metrics.csv` as columns (float64 [num_chunks]), by seed.

    Raises ValueError naming the seed when a file is missing, unreadable, empty
    or lacks one of `REQUIRED_COLUMNS`.
    """
    result = {}
    for seed, run_dir in seed_dirs(sweep).items():
        path = run_dir / METRICS_FILE
        try:
            metrics = load_metrics(path)
        except (OSError, ValueError, TypeError, csv.Error) as error:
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


def load_greedy_policy(path: Path) -> tuple[Config, Policy]:
    """The config and greedy policy of a policy dir (`uavdef_jax.export`) or a run dir.

    A run dir gives its best policy (`best_policy/`). Raises RunDirError,
    ConfigError or CheckpointError when `path` holds no usable policy.
    """
    loaded = load_policy(path) if is_policy_dir(path) else load_run_policy(path, BEST)
    return loaded.config, greedy_policy(loaded.agent, loaded.actor_params)


def find_episode(env: UAVDefenseEnv, policy: Policy, params: EnvParams, key: jax.Array,
                 guidance: str, num_keys: int = SEARCH_KEYS) -> Trajectory:
    """The first of `num_keys` episodes (keys ``fold_in(key, i)``) that `policy` wins.

    The enemy's guidance law is fixed to `guidance` (a name of `GUIDANCE_NAMES`)
    through `collision_course_prob`; without a win, the first episode.
    """
    if guidance not in GUIDANCE_NAMES:
        raise ValueError(f"unknown guidance {guidance!r}; choose from {GUIDANCE_NAMES}")
    if num_keys < 1:
        raise ValueError(f"num_keys={num_keys} must be >= 1")
    params = params.replace(collision_course_prob=float(GUIDANCE_NAMES.index(guidance)))
    first = None
    for i in range(num_keys):
        trajectory = record_episode(env, policy, params, jax.random.fold_in(key, i))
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
    table.write_text(threshold_table(metrics_by_seed))
    return [*paths, table]


def _policy_figures(config: Config, policy: Policy, key: jax.Array, search_keys: int,
                    out: Path) -> list[Path]:
    env = UAVDefenseEnv()
    paths = []
    for num_uavs in TRAJECTORY_SIZES:
        params = config.env.make_params(num_uavs)
        for guidance in GUIDANCE_NAMES:
            trajectory = find_episode(env, policy, params, key, guidance, search_keys)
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

    Each trajectory is the first win among `search_keys` episodes (`find_episode`).

    A missing `sweep_eval` file skips `swarm_size.png` and calls `note` with
    the reason. Raises ValueError, RunDirError, ConfigError or CheckpointError
    on a missing or invalid input, before any figure is written.
    """
    metrics_by_seed = load_sweep_metrics(sweep)
    evaluation = load_sweep_eval(sweep_eval)
    swarm_figure = None if evaluation is None else plot_swarm_size(evaluation)
    config, policy = load_greedy_policy(policy_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = _learning_figures(metrics_by_seed, out)
    if swarm_figure is None:
        note(f"swarm_size.png skipped: no sweep eval at {str(sweep_eval)!r}")
    else:
        paths.append(save_figure(swarm_figure, out / "swarm_size.png"))
    return paths + _policy_figures(config, policy, jax.random.key(episode_seed), search_keys,
                                   out)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", type=Path, required=True,
                        help=f"a multi-seed sweep dir ({SEED_PREFIX}<seed>/ run dirs)")
    parser.add_argument("--policy", type=Path, required=True,
                        help="a policy dir (uavdef_jax.export) or a run dir (its best "
                             "policy) whose episodes are recorded (trajectories, GIF)")
    parser.add_argument("--sweep-eval", type=Path, default=None,
                        help=f"swarm-size evaluation JSON (default: <sweep>/{SWEEP_EVAL_FILE})")
    parser.add_argument("--out", type=Path, default=Path("docs/figures"),
                        help="output dir (default: docs/figures)")
    parser.add_argument("--episode-seed", type=int, default=0,
                        help="PRNG seed of the recorded episodes")
    parser.add_argument("--search-keys", type=positive_int, default=SEARCH_KEYS,
                        help="episodes tried per trajectory figure to find one the policy wins "
                             f"(default: {SEARCH_KEYS})")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad input."""
    args = parse_args(argv)
    sweep_eval = args.sweep_eval or args.sweep / SWEEP_EVAL_FILE
    try:
        paths = make_figures(args.sweep, args.policy, sweep_eval, args.out, args.episode_seed,
                             args.search_keys,
                             note=lambda text: print(f"note: {text}", file=sys.stderr))
    except (ValueError, RunDirError, ConfigError, CheckpointError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print("wrote " + ", ".join(str(path) for path in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
