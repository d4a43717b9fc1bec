"""Evaluate every seed of a multi-seed run at several swarm sizes, with spread and intervals.

What `python -m uavdef_jax.experiments.sweep_eval` runs: each seed's greedy policy
plays the same episodes at every swarm size (zero-shot for sizes it was not
trained with), the baselines play them once, and the results (kept across calls
for sizes evaluated earlier) go to `<run_dir>/sweep_eval.json`.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavdef_jax.baselines import POLICIES, get_policy, require_paper_observation
from uavdef_jax.checks import check_seed
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.evaluation.keys import evaluation_keys
from uavdef_jax.evaluation.policies import evaluation_params, load_run_policy
from uavdef_jax.evaluation.report import write_json
from uavdef_jax.evaluation.rollouts import EpisodeOutcomes, run_episodes
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES, seed_spread, summarize_outcomes
from uavdef_jax.rundir import SWEEP_EVAL_FILE, seed_dirs
from uavdef_jax.training.checkpoint import BEST

LATEST = "latest"  # `checkpoint=LATEST`: each seed's latest checkpoint


def _concatenate(outcomes: Sequence[EpisodeOutcomes]) -> EpisodeOutcomes:
    return EpisodeOutcomes(*(np.concatenate(arrays) for arrays in zip(*outcomes, strict=True)))


def aggregate_seeds(per_seed: dict[int, EpisodeOutcomes]) -> dict[str, Any]:
    """Per-seed summaries, their spread (overall and per guidance law) and the pooled summary."""
    summaries = {seed: summarize_outcomes(outcomes) for seed, outcomes in per_seed.items()}
    spread = seed_spread([s["success_rate"] for s in summaries.values()])
    crash_rates = [s["outcomes"]["crash"] / s["episodes"] for s in summaries.values()]
    return {
        "mean_success": spread["mean"],
        "seed_std": spread["std"],
        "seed_min": spread["min"],
        "seed_max": spread["max"],
        "t_ci95": spread["t_ci95"],
        "per_guidance": {law: seed_spread([s["per_guidance"][law]["success_rate"]
                                           for s in summaries.values()])
                         for law in GUIDANCE_NAMES},
        "mean_crash_rate": float(np.mean(crash_rates)),
        "mean_crashed_uavs_per_episode": float(np.mean(
            [s["crashed_uavs_per_episode"] for s in summaries.values()])),
        "pooled": summarize_outcomes(_concatenate(list(per_seed.values()))),
        "seeds": {str(seed): summary for seed, summary in summaries.items()},
    }


def evaluate_sweep(run_dir: str | Path, sizes: Sequence[int] | None, episodes: int,
                   seed: int = 0, checkpoint: str = BEST,
                   baselines: Sequence[str] | None = None, num_devices: int = 1,
                   scenario: str | None = None) -> dict[str, Any]:
    """Evaluate each seed's policy at every swarm size in `sizes`; write sweep_eval.json.

    Args:
        run_dir: a dir of `seed_<s>/` runs (`train.py --seeds`).
        sizes: swarm sizes, each 1..64 (None: the scenario's, else the trained one).
        episodes: episodes per policy and size (the same episodes for every policy).
        seed: PRNG seed of the evaluation episodes, an integer in [0, 2**32).
        checkpoint: ``best`` (the policy kept for its greedy success) or ``latest``.
            Seeds of one config share one compiled rollout per swarm size.
        baselines: names from `POLICIES` to play the same episodes (default: all).
        num_devices: split the episodes over this many devices (the same results).
        scenario: a registered scenario to evaluate in (`evaluation_params`; default:
            the env the seeds were trained in). Sizes of an earlier call are kept only
            when it evaluated the same scenario.

    Returns:
        The JSON-ready result: `sizes[str(n)]` from `aggregate_seeds` (with its
        `episodes` per seed), `baselines[str(n)][name]` summaries, the settings
        and checkpoints used; sizes of an earlier compatible call are kept.
    """
    check_seed(seed)
    if episodes < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    if sizes is not None and not sizes:
        raise ValueError("give at least one swarm size")
    baseline_policies = {name: get_policy(name) for name in
                         (POLICIES if baselines is None else baselines)}
    run_dir = Path(run_dir)
    policies = {s: load_run_policy(path, None if checkpoint == LATEST else checkpoint)
                for s, path in seed_dirs(run_dir).items()}
    env_config = next(iter(policies.values())).config.env
    if sizes is None:
        sizes = [evaluation_params(env_config, scenario).num_uavs]
    env = UAVDefenseEnv()
    key = evaluation_keys(seed)[0]
    result: dict[str, Any] = {
        "run_dir": str(run_dir), "seed": seed, "seeds": list(policies),
        "checkpoint": checkpoint,
        "checkpoints": {str(s): {"path": str(p.checkpoint), "chunks": p.meta.get("chunks")}
                        for s, p in policies.items()},
        "train_num_uavs": env_config.num_uavs,
        "scenario": scenario or env_config.scenario or None,
        "sizes": {}, "baselines": {}, "seconds": {},
    }
    _keep_earlier_sizes(result, run_dir / SWEEP_EVAL_FILE)
    for size in sizes:
        start = time.perf_counter()
        params = evaluation_params(env_config, scenario, size)
        per_seed = {s: run_episodes(env, p.greedy, params, key, episodes, num_devices,
                                    p.actor_params) for s, p in policies.items()}
        result["sizes"][str(size)] = {"episodes": episodes, **aggregate_seeds(per_seed)}
        try:
            require_paper_observation(params)
        except ValueError:
            result["baselines"][str(size)] = {}
        else:
            result["baselines"][str(size)] = {
                name: summarize_outcomes(run_episodes(env, policy, params, key, episodes,
                                                      num_devices))
                for name, policy in baseline_policies.items()}
        result["seconds"][str(size)] = time.perf_counter() - start
    for part in ("sizes", "baselines", "seconds"):
        result[part] = dict(sorted(result[part].items(), key=lambda item: int(item[0])))
    write_json(run_dir / SWEEP_EVAL_FILE, result)
    return result


def _keep_earlier_sizes(result: dict[str, Any], path: Path) -> None:
    """Copy into `result` the sizes of an earlier file of the same seeds and checkpoints."""
    if not path.exists():
        return
    earlier = json.loads(path.read_text())
    if all(earlier.get(k) == result[k] for k in ("seed", "seeds", "checkpoint", "checkpoints",
                                                  "scenario")):
        for part in ("sizes", "baselines", "seconds"):
            result[part].update(earlier.get(part, {}))


def format_table(result: dict[str, Any]) -> str:
    """A Markdown table: one row per swarm size, learned (mean and spread) vs baselines."""
    names = sorted({name for b in result["baselines"].values() for name in b})
    header = ("| UAVs | episodes per seed | learned, mean over seeds | 95% t interval | "
              "per seed (min-max) | pure pursuit | collision course | crash rate | "
              + " | ".join(names) + " |")
    lines = [header, "|" + "---|" * (header.count("|") - 1)]
    for size, s in result["sizes"].items():
        low, high = s["t_ci95"]
        laws = s["per_guidance"]
        baselines = result["baselines"][size]
        cells = [f"{baselines[n]['success_rate']:.1%}" if n in baselines else "-" for n in names]
        lines.append(
            f"| {size} | {s['episodes']} | {s['mean_success']:.2%} | [{low:.2%}, {high:.2%}] | "
            f"{s['seed_min']:.2%}-{s['seed_max']:.2%} | {laws['pure_pursuit']['mean']:.2%} | "
            f"{laws['collision_course']['mean']:.2%} | {s['mean_crash_rate']:.2%} | "
            + " | ".join(cells) + " |")
    return "\n".join(lines)
