"""Batched rollout of a baseline policy: success rate, outcome breakdown, one picture.

    python -m uavdef_jax.rollout --policy pursuit --num-uavs 5 --episodes 4096 --plot out.png
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax

from uavdef_jax.baselines import POLICIES, get_policy, require_paper_observation
from uavdef_jax.env.environment import make
from uavdef_jax.evaluation import record_episode, run_episodes, summarize_outcomes
from uavdef_jax.viz import plot_trajectory


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", default="pursuit", choices=sorted(POLICIES))
    parser.add_argument("--num-uavs", type=_positive_int, default=5)
    parser.add_argument("--episodes", type=_positive_int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", default=None, help="save one episode's trajectory here")
    parser.add_argument("--json", default=None, help="write the summary as JSON here")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="FIELD=VALUE", help="override an EnvParams field (repeatable)")
    return parser.parse_args(argv)


def parse_overrides(pairs: list[str]) -> dict:
    """`["dt=0.05", "target_velocity=[1, 0]"]` -> `{"dt": 0.05, ...}` (values parsed as JSON)."""
    overrides = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or not name:
            raise ValueError(f"--set expects FIELD=VALUE, got {pair!r}")
        if name == "num_uavs":
            raise ValueError("set the swarm size with --num-uavs, not --set num_uavs")
        try:
            overrides[name] = json.loads(text)
        except json.JSONDecodeError:
            overrides[name] = text
    return overrides


def format_summary(policy: str, summary: dict) -> str:
    """Human-readable lines: overall and per guidance law."""
    def line(label: str, s: dict) -> str:
        if not s["episodes"]:
            return f"{label:<18} no episodes"
        low, high = s["success_ci95"]
        breakdown = ", ".join(f"{k} {v}" for k, v in s["outcomes"].items())
        return (f"{label:<18} success {s['success_rate']:6.1%} "
                f"[95% CI {low:.1%}, {high:.1%}] of {s['episodes']} | {breakdown} | "
                f"mean length {s['mean_episode_length']:.1f}")

    lines = [f"policy {policy}", line("all", summary)]
    lines += [line(name, s) for name, s in summary["per_guidance"].items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    try:
        env, params = make(args.num_uavs, **parse_overrides(args.overrides))
        require_paper_observation(params)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    policy = get_policy(args.policy)
    key_eval, key_plot = jax.random.split(jax.random.key(args.seed))
    start = time.perf_counter()
    summary = summarize_outcomes(run_episodes(env, policy, params, key_eval, args.episodes))
    summary.update(policy=args.policy, num_uavs=args.num_uavs, seed=args.seed,
                   seconds_including_compile=time.perf_counter() - start)
    print(format_summary(args.policy, summary))
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(summary, indent=2))
    if args.plot:
        trajectory = record_episode(env, policy, params, key_plot)
        path = plot_trajectory(trajectory, args.plot, title=f"{args.policy}: ")
        print(f"trajectory figure: {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
