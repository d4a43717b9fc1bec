"""Seeds in one vmapped program: a shared iteration index against a per-seed one.

    python -m benchmarks.seeds [--seeds 5] [--num-envs 64] [--iterations 200] [--repeats 5]

`train.py --seeds` vmaps the fused iteration over seeds. The iteration index
decides the warm-up, the update period, the policy delay and the target
refresh. Passed unbatched (as the runner does) every such `lax.cond` stays a
branch; read from the per-seed state it is batched, and `vmap` turns each
`cond` into a `select` that computes both branches: the actor step on every
update, two full target blends. Both variants run the same iterations from the
same states, timed alternately in one process, and end with the same
parameters. Writes `benchmarks/results/seeds.json` and a section of
`BENCHMARKS.md`.
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

from benchmarks.env import _positive_int, machine_info, machine_line, write_report
from uavdef_jax.config import LearningBudgetWarning, load_config
from uavdef_jax.training.program import make_trainer

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
MARKERS = ("<!-- seeds-benchmark:start -->", "<!-- seeds-benchmark:end -->")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.seeds",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=_positive_int, default=5, help="seeds vmapped")
    parser.add_argument("--num-envs", type=_positive_int, default=64)
    parser.add_argument("--iterations", type=_positive_int, default=200,
                        help="iterations of one timed call (default %(default)s)")
    parser.add_argument("--repeats", type=_positive_int, default=5,
                        help="timed calls per variant (default %(default)s)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE", help="config overrides")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/seeds.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    return parser.parse_args(argv)


def compile_variants(trainer, states, iterations: int) -> dict[str, Any]:
    """`run(states, first_iteration)` with the index shared, and with it per seed."""
    def per_seed(states, first):
        return jax.vmap(trainer.run_iterations, (0, None, 0))(states, iterations, first)

    def shared(states, first):
        return jax.vmap(trainer.run_iterations, (0, None, None))(states, iterations, first)

    seeds = jax.tree.leaves(states)[0].shape[0]
    return {
        "shared index": jax.jit(shared).lower(states, np.int32(0)).compile(),
        "per-seed index": jax.jit(per_seed).lower(
            states, np.zeros(seeds, np.int32)).compile(),
    }


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Time both variants from the same learning states; check they agree."""
    warmup_env_steps = 2 * args.num_envs  # learning from the second iteration on
    total = (2 + (args.repeats + 1) * args.iterations) * args.num_envs
    with warnings.catch_warnings():  # a short measurement, not a run meant to learn
        warnings.simplefilter("ignore", LearningBudgetWarning)
        config = load_config(args.config, [*args.overrides, f"train.num_envs={args.num_envs}",
                                           f"train.warmup_env_steps={warmup_env_steps}",
                                           f"train.total_env_steps={total}"])
    trainer = make_trainer(config)
    keys = jax.random.split(jax.random.key(0), args.seeds)
    start_states = jax.jit(jax.vmap(trainer.init))(keys)
    runs = compile_variants(trainer, start_states, args.iterations)
    first = {"shared index": lambda i: np.int32(i),
             "per-seed index": lambda i: np.full(args.seeds, i, np.int32)}
    states = dict.fromkeys(runs, start_states)
    times: dict[str, list[float]] = {name: [] for name in runs}
    for repeat in range(args.repeats + 1):
        for name, run in runs.items():
            begin = time.perf_counter()
            states[name] = jax.block_until_ready(
                run(states[name], first[name](repeat * args.iterations))[0])
            if repeat:  # the first call fills the buffer past the warm-up
                times[name].append(time.perf_counter() - begin)
    difference = max(float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(
        jax.tree.leaves(states["shared index"].agent.actor_params),
        jax.tree.leaves(states["per-seed index"].agent.actor_params), strict=True))
    updates = config.updates_per_iteration * args.iterations * args.seeds
    rows = {name: {"times_s": t, "best_s": min(t), "median_s": statistics.median(t),
                   "updates_per_s_best": updates / min(t)} for name, t in times.items()}
    return {"config": {"config": str(args.config), "overrides": args.overrides,
                       "seeds": args.seeds,
                       "num_envs": args.num_envs, "iterations": args.iterations,
                       "repeats": args.repeats,
                       "updates_per_iteration": config.updates_per_iteration},
            "variants": rows,
            "speedup_best": rows["per-seed index"]["best_s"] / rows["shared index"]["best_s"],
            "speedup_median": (rows["per-seed index"]["median_s"]
                               / rows["shared index"]["median_s"]),
            "max_abs_actor_param_diff": difference}


def markdown_section(report: dict[str, Any], command: str) -> str:
    machine, config = report["machine"], report["config"]
    lines = [
        MARKERS[0],
        "## Seeds in one program",
        "",
        machine_line(machine, command),
        "",
        f"{config['seeds']} seeds of `{Path(config['config']).name}` vmapped, "
        f"{config['num_envs']} envs each, gradient updates per iteration: "
        f"{config['updates_per_iteration']}; one timed call = {config['iterations']} "
        f"learning iterations, best (median) of {config['repeats']}. Shared index: the "
        "iteration index passed unbatched, as `train.py --seeds` does, so the policy-delay, "
        "target-refresh and warm-up `cond`s stay branches. Per-seed index: read per seed, "
        "so `vmap` computes both branches. Both end with the same actor parameters up to "
        f"{report['max_abs_actor_param_diff']:.2g}.",
        "",
        "| index | s per call | updates/s (all seeds) |",
        "|---|---:|---:|",
    ]
    for name, row in report["variants"].items():
        lines.append(f"| {name} | {row['best_s']:.2f} ({row['median_s']:.2f}) "
                     f"| {row['updates_per_s_best']:.0f} |")
    lines += ["", f"Speed-up of the shared index: **{report['speedup_best']:.2f}x** "
              f"({report['speedup_median']:.2f}x on medians).", MARKERS[1]]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join(["python -m benchmarks.seeds", shlex.join(argv)]).strip()
    report = {"machine": machine_info(), **measure(args)}
    print(f"shared index {report['variants']['shared index']['best_s']:.2f} s, per-seed index "
          f"{report['variants']['per-seed index']['best_s']:.2f} s per call: "
          f"{report['speedup_best']:.2f}x", flush=True)
    write_report(report, args.out, args.markdown, markdown_section(report, command), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
