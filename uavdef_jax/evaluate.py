"""Evaluate a training run: the greedy learned policy against the baselines, with figures.

    python -m uavdef_jax.evaluate --run-dir runs/paper-seed0 --num-uavs 30 --episodes 4096
        [--checkpoint runs/paper-seed0/checkpoints/40] [--seed 0] [--no-figures]
        [--baselines intercept pursuit]

Writes `<run-dir>/eval.json` and a copy `<run-dir>/eval_<N>uav.json` that a
later evaluation at another swarm size leaves alone, and (unless
`--no-figures`) `<run-dir>/figures/`: `trajectory_<N>uav.png`,
`training_curves.png`, `parameter_stats.png`.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from uavdef_jax.agents.ddpg import DDPG, Params, make_ddpg
from uavdef_jax.baselines import POLICIES, Policy, get_policy, require_paper_observation
from uavdef_jax.config import Config, ConfigError, load_config
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.evaluation import record_episode, run_episodes, summarize_outcomes
from uavdef_jax.evaluation.report import format_summary, positive_int, write_json
from uavdef_jax.training.checkpoint import (
    CheckpointError,
    read_meta,
    resolve_checkpoint,
    restore_policy,
)
from uavdef_jax.training.runner import CONFIG_FILE, METRICS_FILE, RunDirError
from uavdef_jax.viz import plot_trajectory
from uavdef_jax.viz.curves import (
    load_metrics,
    plot_parameter_stats,
    plot_training_curves,
    save_figure,
)

EVAL_FILE = "eval.json"
FIGURES_DIR = "figures"
LEARNED = "learned"

# How the learned policy's 95% interval relates to a baseline's: the verdict and its wording.
VERDICTS = {
    "better": "beats {names}",
    "worse": "is worse than {names}",
    "overlapping": "is not distinguishable from {names} (intervals overlap)",
}


def load_run_config(run_dir: Path) -> Config:
    """The resolved config a run saved in `run_dir/config.yaml`.

    Raises:
        RunDirError: the run dir or its config file does not exist.
        ConfigError: the config file is invalid.
    """
    if not run_dir.is_dir():
        raise RunDirError(f"run dir {str(run_dir)!r} does not exist")
    if not (run_dir / CONFIG_FILE).is_file():
        raise RunDirError(f"run dir {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
    return load_config(run_dir / CONFIG_FILE)


def greedy_policy(agent: DDPG, actor_params: Params) -> Policy:
    """The learned actor without exploration noise, as a `policy(key, obs [N, D], params)`.

    Returns actions [N, 2] in physical units. The parameters are baked into the
    closure, so each call of this function compiles its own rollout.
    """

    def policy(key: jax.Array, obs: jax.Array, params: EnvParams) -> jax.Array:
        del key, params
        return agent.act(actor_params, obs)

    return policy


def restore_actor(agent: DDPG, params: EnvParams, path: Path) -> Params:
    """The actor parameters of checkpoint `path`, checked against `agent`'s shapes.

    Raises CheckpointError if the checkpoint is partial or its actor has other shapes.
    """
    template = jax.eval_shape(agent.actor.init, jax.random.key(0),
                              jnp.zeros((params.observation_dim,), jnp.float32))
    return restore_policy(path, template)


def compare(learned: dict, baseline: dict) -> str:
    """A key of `VERDICTS`: "better"/"worse" when the 95% intervals are disjoint."""
    low, high = learned["success_ci95"]
    baseline_low, baseline_high = baseline["success_ci95"]
    if low > baseline_high:
        return "better"
    if high < baseline_low:
        return "worse"
    return "overlapping"


def evaluate_run(run_dir: str | Path, num_uavs: int | None = None, episodes: int | None = None,
                 seed: int = 0, checkpoint: str | Path | None = None, figures: bool = True,
                 baselines: Sequence[str] | None = None) -> dict[str, Any]:
    """Evaluate a run's greedy policy and the baselines on the same episodes; write eval.json.

    Args:
        run_dir: a dir written by `run_training` (config.yaml, checkpoints/, metrics.csv).
        num_uavs: swarm size to evaluate at, 1..64 (default: the trained one).
        episodes: episodes per policy (default: the config's `train.eval_episodes`).
        seed: PRNG seed; every policy plays the episodes drawn from it.
        checkpoint: a checkpoint dir (default: the run's latest).
        figures: also write the trajectory, training-curve and parameter figures.
        baselines: names from `POLICIES` to compare with (default: all of them).

    Returns:
        The JSON-ready result that was written to `run_dir/eval.json` and
        `run_dir/eval_<num_uavs>uav.json`: `learned` and `baselines[name]`
        summaries (`summarize_outcomes`), `comparison[name]` (a `VERDICTS` key),
        the settings, `files` written and `notes` on anything skipped.

    Raises:
        RunDirError, ConfigError: no usable run in `run_dir`.
        CheckpointError: no, partial or incompatible checkpoint.
        ValueError: `num_uavs` outside 1..64, `episodes` < 1 or an unknown baseline.
    """
    baseline_policies = {name: get_policy(name) for name in
                         (POLICIES if baselines is None else baselines)}
    run_dir = Path(run_dir)
    config = load_run_config(run_dir)
    episodes = config.train.eval_episodes if episodes is None else episodes
    if episodes < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    params = config.env.make_params(num_uavs)
    num_uavs = params.num_uavs
    path = resolve_checkpoint(run_dir, checkpoint)
    meta = read_meta(path)
    agent = make_ddpg(config.agent, (params.accel_tangential_max, params.accel_normal_max))
    policy = greedy_policy(agent, restore_actor(agent, params, path))

    env = UAVDefenseEnv()
    key_eval, key_plot = jax.random.split(jax.random.key(seed))
    notes = []
    start = time.perf_counter()
    learned = summarize_outcomes(run_episodes(env, policy, params, key_eval, episodes))
    baseline_summaries = {}
    try:
        require_paper_observation(params)
    except ValueError as error:
        notes.append(f"baselines skipped: {error}")
    else:
        baseline_summaries = {
            name: summarize_outcomes(run_episodes(env, baseline, params, key_eval, episodes))
            for name, baseline in baseline_policies.items()}
    result = {
        "run_dir": str(run_dir),
        "checkpoint": str(path),
        "checkpoint_chunks": meta.get("chunks"),
        "num_uavs": num_uavs,
        "train_num_uavs": config.env.num_uavs,
        "episodes": episodes,
        "seed": seed,
        LEARNED: learned,
        "baselines": baseline_summaries,
        "comparison": {name: compare(learned, s) for name, s in baseline_summaries.items()},
        "seconds_including_compile": time.perf_counter() - start,
        "files": [],
        "notes": notes,
    }
    if figures:
        result["files"] += write_figures(run_dir, env, policy, params, key_plot, notes)
    eval_path, copy_path = run_dir / EVAL_FILE, run_dir / f"eval_{num_uavs}uav.json"
    result["files"] += [str(eval_path), str(copy_path)]
    write_json(eval_path, result)
    shutil.copyfile(eval_path, copy_path)
    return result


def write_figures(run_dir: Path, env: UAVDefenseEnv, policy: Policy, params: EnvParams,
                  key: jax.Array, notes: list[str]) -> list[str]:
    """Write one recorded episode of `policy` and the run's training figures.

    Figures go to `run_dir/figures/`; without a readable metrics.csv the
    training figures are skipped and a note is appended to `notes`.
    Returns the paths written.
    """
    directory = run_dir / FIGURES_DIR
    trajectory = record_episode(env, policy, params, key)
    paths = [plot_trajectory(trajectory, directory / f"trajectory_{params.num_uavs}uav.png",
                             title=f"{LEARNED}, {params.num_uavs} UAVs: ")]
    try:
        metrics = load_metrics(run_dir / METRICS_FILE)
    except (OSError, ValueError) as error:
        notes.append(f"training figures skipped: {error}")
    else:
        paths.append(save_figure(plot_training_curves(metrics), directory / "training_curves.png"))
        paths.append(save_figure(plot_parameter_stats(metrics),
                                 directory / "parameter_stats.png"))
    return [str(path) for path in paths]


def format_comparison(result: dict[str, Any]) -> str:
    """Two lines: learned success with its interval vs each baseline, and the verdicts."""
    learned = result[LEARNED]
    low, high = learned["success_ci95"]
    head = f"{LEARNED} {learned['success_rate']:.1%} [{100 * low:.1f}, {100 * high:.1f}]"
    if not result["baselines"]:
        return f"{head}; no baselines"
    ranked = sorted(result["baselines"].items(), key=lambda item: -item[1]["success_rate"])
    scores = ", ".join(f"{name} {s['success_rate']:.1%}" for name, s in ranked)
    groups: dict[str, list[str]] = {}
    for name, _ in ranked:
        groups.setdefault(result["comparison"][name], []).append(name)
    verdicts = "; ".join(VERDICTS[verdict].format(names=" and ".join(names))
                         for verdict, names in groups.items())
    return (f"{head} vs {scores}\n"
            f"the {LEARNED} policy {verdicts} (95% Wilson intervals, "
            f"{result['episodes']} episodes each)")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, required=True, help="the training run's dir")
    parser.add_argument("--num-uavs", type=positive_int, default=None,
                        help="swarm size, 1..64 (default: the trained one)")
    parser.add_argument("--episodes", type=positive_int, default=None,
                        help="episodes per policy (default: the config's train.eval_episodes)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a checkpoint dir (default: the run's latest)")
    parser.add_argument("--baselines", nargs="*", choices=sorted(POLICIES), default=None,
                        metavar="NAME", help=f"baselines to compare with, of {sorted(POLICIES)} "
                        f"(default: all; none if the flag has no names)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-figures", action="store_true", help="write eval.json only")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad run or checkpoint."""
    args = parse_args(argv)
    try:
        result = evaluate_run(args.run_dir, num_uavs=args.num_uavs, episodes=args.episodes,
                              seed=args.seed, checkpoint=args.checkpoint,
                              figures=not args.no_figures, baselines=args.baselines)
    except (ConfigError, CheckpointError, RunDirError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"checkpoint {result['checkpoint']} (trained with {result['train_num_uavs']} UAVs), "
          f"evaluated with {result['num_uavs']} UAVs, seed {result['seed']}")
    print(format_summary(LEARNED, result[LEARNED]))
    print(format_comparison(result))
    for note in result["notes"]:
        print(f"note: {note}", file=sys.stderr)
    print("wrote " + ", ".join(result["files"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
