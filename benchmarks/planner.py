"""The PRIVILEGED planner's success against its compute on the hard scenario, and a sanity check.

    python -m benchmarks.planner [--episodes 1000] [--seed 0] [--max-point-seconds 600]
        [--out benchmarks/results/planner.json]

The hard scenario is `make(3, attack_radius=2.0, kill_prob_max=0.6)`. Every point plays
the same episodes (evaluation seed `--seed`, as `python -m uavdef_jax.rollout` does),
and so do the references: the intercept baseline (noisy observations) and the
privileged heuristic the planner starts from. Each point reports its success with the
95% Wilson interval, the env steps simulated per decision and the wall time per
decision (the run's seconds, compile excluded, over the decisions of running episodes;
all episodes are batched, so this is a throughput, not one decision's latency). The
points run cheapest first; a point whose estimated time (the previous point's seconds
scaled by the ratio of candidate rollouts per decision) exceeds `--max-point-seconds`
is skipped. Last, the default config plays the paper's default scenario (`make(5)`).
Writes the JSON report to `--out` and prints a Markdown table (docs/planner.md).
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from benchmarks.env import _seed, machine_info
from uavdef_jax.baselines import intercept_policy
from uavdef_jax.env.environment import make
from uavdef_jax.evaluation.keys import evaluation_keys
from uavdef_jax.evaluation.report import positive_int, write_json
from uavdef_jax.evaluation.rollouts import run_episodes
from uavdef_jax.evaluation.stats import summarize_outcomes
from uavdef_jax.planner import (
    DEFAULT_CONFIG,
    PRIVILEGED,
    PlannerConfig,
    planner_summary,
    run_privileged_heuristic,
)

HARD = {"num_uavs": 3, "attack_radius": 2.0, "kill_prob_max": 0.6}
# (label, knobs over DEFAULT_CONFIG), cheapest first.
POINTS = (
    ("S8 I1", {"num_samples": 8, "num_iterations": 1, "num_elites": 4}),
    ("S16 I2", {"num_samples": 16, "num_iterations": 2, "num_elites": 4}),
    ("S64 I3 H40", {"horizon": 40}),
    ("S64 I3 joint", {"per_uav": False}),
    ("S64 I3 (default)", {}),
    ("S64 I3 F16", {"num_futures": 16}),
    ("S64 I3 F16 joint", {"num_futures": 16, "per_uav": False}),
    ("S256 I4", {"num_samples": 256, "num_iterations": 4, "num_elites": 32}),
    ("S1024 I4", {"num_samples": 1024, "num_iterations": 4, "num_elites": 64}),
)
QUICK_POINTS = (("S4 I1", {"num_samples": 4, "num_iterations": 1, "num_elites": 2,
                           "horizon": 20}),)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.planner",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=positive_int, default=1000)
    parser.add_argument("--seed", type=_seed, default=0)
    parser.add_argument("--max-point-seconds", type=float, default=600.0,
                        help="skip a point estimated to take longer (default %(default)s)")
    parser.add_argument("--quick", action="store_true",
                        help="one tiny point and 16 episodes (a smoke run)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/planner.json"))
    return parser.parse_args(argv)


def reference(outcomes) -> dict[str, Any]:
    """The success rate, its interval and the outcomes of a reference policy."""
    summary = summarize_outcomes(outcomes)
    return {key: summary[key] for key in ("success_rate", "success_ci95", "outcomes")}


def point(label: str, config: PlannerConfig, env, params, key, episodes: int) -> dict[str, Any]:
    """One point of the curve: `planner_summary`, its per-guidance breakdown cut to the rates."""
    summary = planner_summary(env, params, key, episodes, config)
    row = {"label": label, "planner": dataclasses.asdict(config),
           **{key: summary[key] for key in ("success_rate", "success_ci95", "outcomes",
                                            "mean_episode_length", "compute")},
           "per_guidance_success": {law: s["success_rate"]
                                    for law, s in summary["per_guidance"].items()}}
    compute = row["compute"]
    low, high = row["success_ci95"]
    print(f"{label}: {row['success_rate']:.1%} [{low:.1%}, {high:.1%}], "
          f"{compute['env_steps_per_decision']:.0f} env steps and "
          f"{1e3 * compute['seconds_per_decision']:.2f} ms per decision, "
          f"{compute['seconds']:.0f} s + compile {compute['compile_seconds']:.0f} s", flush=True)
    return row


def markdown_table(report: dict[str, Any]) -> str:
    """The curve as a Markdown table."""
    lines = ["| point | samples x iterations (elites) | futures | per UAV | horizon | success "
             "[95% CI] | env steps / decision | ms / decision |",
             "|---|---|---:|---|---:|---|---:|---:|"]
    for row in report["points"]:
        knobs, compute = row["planner"], row["compute"]
        low, high = row["success_ci95"]
        futures = knobs["num_futures"] or "exact"
        lines.append(
            f"| {row['label']} | {knobs['num_samples']} x {knobs['num_iterations']} "
            f"({knobs['num_elites']}) | {futures} | {'yes' if knobs['per_uav'] else 'no'} | "
            f"{knobs['horizon']} | {row['success_rate']:.1%} [{low:.1%}, {high:.1%}] | "
            f"{compute['env_steps_per_decision']:.0f} | "
            f"{1e3 * compute['seconds_per_decision']:.2f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    episodes = 16 if args.quick else args.episodes
    points = QUICK_POINTS if args.quick else POINTS
    env, params = make(**HARD)
    key = evaluation_keys(args.seed)[0]
    start = time.perf_counter()
    report: dict[str, Any] = {
        "machine": machine_info(),
        "command": " ".join(["python -m benchmarks.planner", shlex.join(argv)]).strip(),
        "privileged": PRIVILEGED, "scenario": HARD, "episodes": episodes, "seed": args.seed,
        "references": {
            "intercept": reference(run_episodes(env, intercept_policy, params, key, episodes)),
            "privileged_heuristic": reference(
                run_privileged_heuristic(env, params, key, episodes))},
        "points": [], "skipped": []}
    for label, knobs in points:
        config = dataclasses.replace(DEFAULT_CONFIG, **knobs)
        if report["points"]:
            last = report["points"][-1]
            estimate = last["compute"]["seconds"] * config.candidates_per_decision() / (
                last["planner"]["num_samples"] * last["planner"]["num_iterations"])
            if estimate > args.max_point_seconds:
                report["skipped"].append({"label": label, "estimated_seconds": estimate})
                print(f"{label}: skipped, estimated {estimate:.0f} s", flush=True)
                continue
        report["points"].append(point(label, config, env, params, key, episodes))
    default_params = make(5)[1]
    report["default_scenario"] = {
        "scenario": {"num_uavs": 5},
        "intercept": reference(run_episodes(env, intercept_policy, default_params, key,
                                            episodes)),
        "planner": point("default scenario, default config", DEFAULT_CONFIG, env,
                         default_params, key, episodes)}
    report["seconds"] = time.perf_counter() - start
    write_json(args.out, report)
    print(markdown_table(report))
    print(f"wrote {args.out} ({report['seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
