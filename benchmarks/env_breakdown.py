"""Where the time of one env step goes: the same rollout with parts of the step removed.

Run from the repository root: `python -m benchmarks.env_breakdown [--num-envs N]
[--num-uavs N] [--steps N] [--repeats N]`. Every variant is the jitted random-action
`lax.scan` of `benchmarks.env` on one device; the differences between variants (run
in one process, their timed calls alternating, best of them) estimate the cost of each
part. Writes `benchmarks/results/env_breakdown.json` and its own section of BENCHMARKS.md.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp

import uavdef_jax
from benchmarks.env import (
    TimedRollout,
    _positive_int,
    _rate,
    call_alternating,
    machine_info,
    make_rollout,
    write_report,
)
from uavdef_jax.env.draws import sample_step_draws

MARKERS = ("<!-- env-breakdown:start -->", "<!-- env-breakdown:end -->")


def variants(env, params, num_envs: int) -> dict[str, Callable]:
    """`step(key, state, action) -> (obs, state, reward)` of each variant, batched."""
    draw = jax.vmap(sample_step_draws, in_axes=(0, None))

    def batched(method):
        return jax.vmap(method, in_axes=(0, 0, 0, None))

    def full(key, state, action):
        return batched(env.step)(jax.random.split(key, num_envs), state, action, params)[:3]

    def no_auto_reset(key, state, action):
        draws = draw(jax.random.split(key, num_envs), params)
        return batched(env.step_without_reset)(state, action, draws, params)[:3]

    def no_env_draws(key, state, action):
        one = draw(key[None], params)  # one env's draws, shared: no per-env threefry
        draws = jax.tree.map(lambda x: jnp.broadcast_to(x, (num_envs, *x.shape[1:])), one)
        return batched(env.step_with_draws)(state, action, draws, params)[:3]

    def draws_only(key, state, action):
        draws = draw(jax.random.split(key, num_envs), params)
        return jax.tree.leaves(draws), state, action

    def harness_only(key, state, action):
        keys = jax.random.key_data(jax.random.split(key, num_envs))
        return keys.astype(jnp.float32), state, action

    return {"env.step": full, "without auto-reset": no_auto_reset,
            "without the env's random draws": no_env_draws,
            "random draws only (no physics)": draws_only, "harness only": harness_only}


def measure(num_envs: int, num_uavs: int, steps: int, repeats: int) -> list[dict]:
    """Best ms per step and agent-steps/s of every variant."""
    env, params = uavdef_jax.make(num_uavs)
    high = jnp.asarray(env.action_space(params).high)

    def sample_action(key):
        return jax.random.uniform(key, (num_envs, *high.shape), minval=-high, maxval=high)

    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(
        jax.random.split(jax.random.key(0), num_envs), params)
    timed = {name: TimedRollout(make_rollout(step, sample_action, steps), state)
             for name, step in variants(env, params, num_envs).items()}
    call_alternating(list(timed.values()), repeats)
    rows = []
    for name, rollout in timed.items():
        ms_per_step = min(rollout.times_s) / steps * 1e3
        rows.append({"variant": name, "ms_per_step": ms_per_step,
                     "agent_steps_per_s": num_envs * num_uavs / (ms_per_step / 1e3)})
        print(f"{name:<34} {ms_per_step:7.2f} ms/step", flush=True)
    return rows


def markdown_section(report: dict) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    machine, config, rows = report["machine"], report["config"], report["rows"]
    total = rows[0]["ms_per_step"]
    lines = [
        MARKERS[0],
        "## Where an env step's time goes",
        "",
        f"Machine: {machine['cpu']}, {machine['cores']} cores, JAX {machine['jax']}, "
        f"{machine['date']}. Command: `{config['command']}`",
        "",
        f"{config['num_envs']} envs x {config['num_uavs']} UAVs, one device; each variant is "
        "the `benchmarks.env` rollout with parts of the step removed (best of "
        f"{config['repeats']} calls of {config['steps']} steps, the variants' calls "
        "alternating).",
        "",
        "| variant | ms per step | share of env.step | agent-steps/s |",
        "|---|---:|---:|---:|",
    ]
    lines += [f"| {r['variant']} | {r['ms_per_step']:.2f} | {r['ms_per_step'] / total:.0%} "
              f"| {_rate(r['agent_steps_per_s'])} |" for r in rows]
    return "\n".join([*lines, MARKERS[1]]) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.env_breakdown",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=_positive_int, default=4096)
    parser.add_argument("--num-uavs", type=_positive_int, default=5)
    parser.add_argument("--steps", type=_positive_int, default=50)
    parser.add_argument("--repeats", type=_positive_int, default=5)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/env_breakdown.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    args = parser.parse_args(argv)
    rows = measure(args.num_envs, args.num_uavs, args.steps, args.repeats)
    command = "python -m benchmarks.env_breakdown " + " ".join(argv or sys.argv[1:])
    report = {"machine": machine_info(), "rows": rows,
              "config": {"num_envs": args.num_envs, "num_uavs": args.num_uavs,
                         "steps": args.steps, "repeats": args.repeats,
                         "command": command.strip()}}
    write_report(report, args.out, args.markdown, markdown_section(report), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
