"""PBT's exploit step against the chunk it follows, timed side by side in one run.

    python -m benchmarks.pbt [--pbt configs/pbt/hard.yaml] [--iterations 5] [--repeats 3]

Builds the PBT file's first population at the file's own shapes (its P members'
train states stacked on the member axis, as `train.py --pbt` trains them), lets
it collect one iteration past a replay batch, then times, in turn on the same
state and `--repeats` times each: `--iterations` learning iterations of the
population's compiled chunk program, the members' greedy evaluation on their
selection episodes (both arms of a PBT/random-search comparison run both every
chunk), and one exploit step (ranking, copying the replaced members' networks,
optimiser states and, with `copy_replay`, replay buffers, perturbing their
values; its rows and lineage file on the host are not timed). The report gives
each one's median seconds and the exploit step's share of one chunk of the
file's length (its iterations at the measured pace, plus one greedy
evaluation). Only the warm-up is shortened (`train.warmup_env_steps=1`: the
untimed first iteration fills the buffer past a batch), so that every timed
iteration learns. Writes
`benchmarks/results/pbt.json` and a section of `BENCHMARKS.md`.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

from benchmarks.env import _positive_int, machine_line, run_benchmark, timed
from uavdef_jax.config import LearningBudgetWarning
from uavdef_jax.experiments.pbt import load_pbt
from uavdef_jax.training.pbt import exploit_and_explore
from uavdef_jax.training.program import make_trainer
from uavdef_jax.training.runner import (
    chunk_runner,
    chunk_sizes,
    compile_greedy_eval,
    greedy_eval_key,
    initial_state,
)
from uavdef_jax.training.traced import stacked_values

DEFAULT_PBT = Path(__file__).resolve().parents[1] / "configs" / "pbt" / "hard.yaml"
MARKERS = ("<!-- pbt-benchmark:start -->", "<!-- pbt-benchmark:end -->")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.pbt",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--pbt", type=Path, default=DEFAULT_PBT, help="a PBT file")
    parser.add_argument("--iterations", type=_positive_int, default=5,
                        help="learning iterations per timed chunk call (default %(default)s)")
    parser.add_argument("--repeats", type=_positive_int, default=3,
                        help="timed calls of each program (default %(default)s)")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE", help="overrides of the PBT file's base")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/pbt.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    return parser.parse_args(argv)


def population_start(spec):
    """The first population's trainer, traced values [P], stacked train state and greedy
    evaluation keys [P]."""
    members = spec.members(Path(tempfile.gettempdir()))[:spec.population]
    configs = [member.config for member in members]
    trainer = make_trainer(configs[0])
    values = stacked_values(configs, spec.fields)
    states = [initial_state(trainer, config.train.seed,
                            jax.tree.map(lambda column, i=index: column[i], values))
              for index, config in enumerate(configs)]
    state = jax.tree.map(lambda *leaves: jax.numpy.stack(leaves), *states)
    keys = jax.numpy.stack([greedy_eval_key(member.greedy_seed) for member in members])
    return trainer, values, state, keys


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Median seconds of a chunk call, a greedy evaluation and an exploit step."""
    with warnings.catch_warnings():  # a short measurement, not a run meant to learn
        warnings.simplefilter("ignore", LearningBudgetWarning)
        spec = load_pbt(args.pbt, [*args.overrides, "train.warmup_env_steps=1"])
    base = spec.initial[0][0]
    trainer, values, state, keys = population_start(spec)
    run_chunk = chunk_runner(trainer.config, spec.fields, batched=True)
    success_rate = compile_greedy_eval(trainer, batched=True)
    policy_params = jax.vmap(trainer.agent.policy_params)
    seeds = np.asarray(spec.seeds[:1], np.int64)
    state, _ = run_chunk(values, state, 1)  # the warm-up: the buffer then holds a batch
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {"chunk_call": [], "greedy_eval": [], "exploit": []}
    # The first call of each compiles it; the timed ones follow.
    for call in range(args.repeats + 1):
        chunk_s, (state, _) = timed(run_chunk, values, state, args.iterations)
        greedy_s, greedy = timed(success_rate, policy_params(state.agent), keys)
        scores = np.asarray(greedy) + rng.uniform(0, 1e-3, spec.population)  # distinct ranks
        exploit_s, (state, values, _) = timed(exploit_and_explore, state, values, scores,
                                              seeds, 2 * (call + 1), spec.plan)
        values = jax.device_get(values)  # on the host, as `train.py --pbt` keeps them
        if call:
            for name, seconds in zip(times, (chunk_s, greedy_s, exploit_s), strict=True):
                times[name].append(seconds)
    median = {name: float(np.median(calls)) for name, calls in times.items()}
    iteration_s = median["chunk_call"] / args.iterations
    chunk_iterations = chunk_sizes(base)[0]
    chunk_s = chunk_iterations * iteration_s + median["greedy_eval"]
    print(f"iteration {iteration_s:.3f} s, greedy evaluation {median['greedy_eval']:.2f} s, "
          f"exploit step {median['exploit']:.3f} s: {median['exploit'] / chunk_s:.2%} of a "
          f"{chunk_iterations}-iteration chunk ({chunk_s:.1f} s)", flush=True)
    return {"config": {"pbt": str(args.pbt), "overrides": args.overrides,
                       "population": spec.population, "num_envs": base.train.num_envs,
                       "replay_capacity": base.replay.capacity,
                       "copy_replay": spec.plan.copy_replay, "replaced": spec.plan.replaced,
                       "iterations": args.iterations, "repeats": args.repeats,
                       "chunk_iterations": chunk_iterations,
                       "greedy_eval_episodes": base.train.greedy_eval_episodes},
            "seconds": times, "median_s": median, "iteration_s": iteration_s,
            "chunk_s": chunk_s, "exploit_share_of_chunk": median["exploit"] / chunk_s}


def markdown_section(report: dict[str, Any], command: str) -> str:
    config, median = report["config"], report["median_s"]
    copied = "networks, optimiser states and replay buffers" if config["copy_replay"] else (
        "networks and optimiser states")
    return "\n".join([
        MARKERS[0],
        "## PBT's exploit step",
        "",
        machine_line(report["machine"], command),
        "",
        f"The first population of `{Path(config['pbt']).name}`: {config['population']} "
        f"members at {config['num_envs']} envs, replay capacity {config['replay_capacity']:,} "
        f"each; an exploit step replaces {config['replaced']} of them ({copied} copied). "
        f"Medians of {config['repeats']} calls, taken in turn on the same state; a chunk is "
        f"{config['chunk_iterations']} iterations plus one greedy evaluation "
        f"({config['greedy_eval_episodes']} episodes per member).",
        "",
        "| learning iteration, s | greedy evaluation, s | chunk, s | exploit step, s "
        "| exploit step / chunk |",
        "|---:|---:|---:|---:|---:|",
        f"| {report['iteration_s']:.3f} | {median['greedy_eval']:.2f} | {report['chunk_s']:.1f} "
        f"| {median['exploit']:.3f} | {report['exploit_share_of_chunk']:.2%} |",
        MARKERS[1],
    ]) + "\n"


def main(argv: list[str] | None = None) -> int:
    return run_benchmark("benchmarks.pbt", argv, parse_args, measure, markdown_section,
                         MARKERS)


if __name__ == "__main__":
    sys.exit(main())
