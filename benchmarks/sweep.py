"""Sweep throughput: S members in one compiled program against the same S runs one by one.

    python -m benchmarks.sweep [--sizes 1 2 4] [--num-envs 1024] [--iterations 20]

The members differ in a traced value (the actor learning rate, log-spaced over
[5e-5, 4e-4]), as the members of a `train.py --sweep` group do. "One program" is
the vmapped program `train.py --sweep` compiles once for the group; "one by one"
compiles and runs each member's own program, as S separate `train.py` runs
would (their configs differ, so each compiles). Both start from the same states
and run the same learning iterations; the times include compilation (a run's
cost) and, separately, exclude it. Writes `benchmarks/results/sweep.json` and a
section of `BENCHMARKS.md`.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

from benchmarks.env import _positive_int, machine_line, run_benchmark, timed
from uavdef_jax.config import LearningBudgetWarning, load_config
from uavdef_jax.training.program import make_trainer
from uavdef_jax.training.traced import stacked_values, with_values

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
MARKERS = ("<!-- sweep-benchmark:start -->", "<!-- sweep-benchmark:end -->")
SWEPT = ("agent.actor_lr",)
LR_RANGE = (5e-5, 4e-4)


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.sweep",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=_positive_int, nargs="+", default=[1, 2, 4],
                        help="sweep sizes S (default %(default)s)")
    parser.add_argument("--num-envs", type=_positive_int, default=1024)
    parser.add_argument("--iterations", type=_positive_int, default=20,
                        help="learning iterations of each timed program (default %(default)s)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE", help="config overrides")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/sweep.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    return parser.parse_args(argv)


def member_configs(base, size: int) -> list:
    """`size` configs of `base` with log-spaced actor learning rates."""
    rates = np.geomspace(*LR_RANGE, size) if size > 1 else [base.agent.actor_lr]
    return [dataclasses.replace(base, agent=dataclasses.replace(base.agent, actor_lr=float(r)))
            for r in rates]


def one_program(configs: list, state, iterations: int) -> dict[str, float]:
    """Compile the vmapped group program once and run it twice (with and without compiling)."""
    values = stacked_values(configs, SWEPT)

    def run(values, state):
        trainer = make_trainer(with_values(configs[0], values))
        return trainer.run_iterations(state, iterations, 1)

    states = jax.tree.map(lambda leaf: jax.numpy.stack([leaf] * len(configs)), state)
    program = jax.jit(jax.vmap(run))
    first, _ = timed(program, values, states)
    again, _ = timed(program, values, states)
    return {"with_compile_s": first, "run_s": again}


def one_by_one(configs: list, state, iterations: int) -> dict[str, float]:
    """Compile and run each member's own program in turn (summed over members)."""
    first = again = 0.0
    for config in configs:
        program = jax.jit(make_trainer(config).run_iterations, static_argnums=(1, 2))
        first += timed(program, state, iterations, 1)[0]
        again += timed(program, state, iterations, 1)[0]
    return {"with_compile_s": first, "run_s": again}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Both ways for every sweep size, from the same learning start state."""
    total = (args.iterations + 1) * args.num_envs  # one warm-up iteration, then learning
    with warnings.catch_warnings():  # a short measurement, not a run meant to learn
        warnings.simplefilter("ignore", LearningBudgetWarning)
        base = load_config(args.config, [*args.overrides, f"train.num_envs={args.num_envs}",
                                         f"train.warmup_env_steps={args.num_envs}",
                                         f"train.total_env_steps={total}"])
    trainer = make_trainer(base)
    state = jax.jit(trainer.init)(jax.random.key(0))
    # The warm-up iteration fills the buffer past a batch, so every timed one learns.
    state, _ = jax.jit(lambda s: trainer.run_iterations(s, 1, 0))(state)
    rows = []
    for size in args.sizes:
        configs = member_configs(base, size)
        together = one_program(configs, state, args.iterations)
        apart = one_by_one(configs, state, args.iterations)
        rows.append({"members": size, "one_program": together, "one_by_one": apart,
                     "speedup_with_compile": apart["with_compile_s"] / together["with_compile_s"],
                     "speedup_run": apart["run_s"] / together["run_s"]})
        print(f"S={size}: one program {together['with_compile_s']:.1f} s "
              f"({together['run_s']:.1f} s without compiling), one by one "
              f"{apart['with_compile_s']:.1f} s ({apart['run_s']:.1f} s)", flush=True)
    return {"config": {"config": str(args.config), "overrides": args.overrides,
                       "num_envs": args.num_envs, "iterations": args.iterations,
                       "swept": list(SWEPT), "updates_per_iteration": base.updates_per_iteration},
            "sizes": rows}


def markdown_section(report: dict[str, Any], command: str) -> str:
    machine, config = report["machine"], report["config"]
    lines = [
        MARKERS[0],
        "## Sweeps in one program",
        "",
        machine_line(machine, command),
        "",
        f"S members of `{Path(config['config']).name}` at {config['num_envs']} envs that "
        f"differ in a traced value ({', '.join(config['swept'])}), {config['iterations']} "
        f"learning iterations each ({config['updates_per_iteration']} updates per "
        "iteration). One program: the vmapped group program of `train.py --sweep`, "
        "compiled once. One by one: each member's own program, compiled and run in turn.",
        "",
        "| members | one program, s (without compiling) | one by one, s (without compiling) "
        "| speed-up | speed-up without compiling |",
        "|---:|---:|---:|---:|---:|",
    ]
    for row in report["sizes"]:
        together, apart = row["one_program"], row["one_by_one"]
        lines.append(f"| {row['members']} | {together['with_compile_s']:.1f} "
                     f"({together['run_s']:.1f}) | {apart['with_compile_s']:.1f} "
                     f"({apart['run_s']:.1f}) | {row['speedup_with_compile']:.2f}x | "
                     f"{row['speedup_run']:.2f}x |")
    lines.append(MARKERS[1])
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    return run_benchmark("benchmarks.sweep", argv, parse_args, measure, markdown_section,
                         MARKERS)


if __name__ == "__main__":
    sys.exit(main())
