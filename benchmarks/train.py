"""Training throughput: the fused training program vs the same pieces driven from Python.

Run from the repository root: `python -m benchmarks.train` (`--help` for the options).

For every `--num-envs`, one config (`--config`, then `--set` overrides, then this script's
own: num_envs, a warm-up just long enough to fill one gradient batch, total_env_steps
covering the whole measurement and, if the config's buffer is too small for one
iteration, a larger `replay.capacity`) is measured two ways from the same initial state:

- fused: one jitted `Trainer.run_iterations(state, --iterations)` call (a `lax.scan` of
  `Trainer.iteration`), the state donated;
- unfused: a Python loop over the same iterations calling jitted pieces, split as
  `Trainer.iteration` splits them: the key split, `collect` (state donated), `store`
  (replay donated) and `learn` (agent and replay donated), with `block_until_ready` only
  after the last iteration (no host sync inside the loop).

Both are compiled ahead of time (`jit(...).lower(...).compile()`, timed as the compile
time) and warmed up until every timed iteration does its gradient updates. The timed
fused calls and unfused loops alternate, `--repeats` of each; both modes then hold the
same number of iterations from the same start, and the largest difference between their
actor parameters is recorded (0 when the loop computes exactly what the program does).
Last, each piece is timed alone (chained calls), to show where an iteration's time goes.
Results go to a JSON file and to this script's own section of a Markdown file.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np

from benchmarks.env import _positive_int, _rate, _seed, machine_info, machine_line, write_report
from uavdef_jax.config import Config, load_config
from uavdef_jax.training.program import Trainer, TrainState, make_trainer

DEFAULT_CONFIG = Path("configs/default.yaml")
FALLBACK_CONFIG = Path("configs/paper.yaml")
DEFAULTS = {"num_envs": [64, 1024, 4096], "iterations": 20, "repeats": 5}
PIECE_REPEATS = 3  # chained runs of each piece alone (best of)
MARKERS = ("<!-- train-benchmark:start -->", "<!-- train-benchmark:end -->")

Row = dict[str, Any]


# ----------------------------------------------------------------------------- arguments


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Parse the command line (`--config` defaults to default.yaml, else paper.yaml)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.train",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=_positive_int, nargs="+",
                        default=DEFAULTS["num_envs"], help="batch sizes (default %(default)s)")
    parser.add_argument("--iterations", type=_positive_int, default=DEFAULTS["iterations"],
                        help="training iterations of one timed call (default %(default)s)")
    parser.add_argument("--repeats", type=_positive_int, default=DEFAULTS["repeats"],
                        help="timed calls of each mode per size (default %(default)s)")
    parser.add_argument("--config", type=Path,
                        default=DEFAULT_CONFIG if DEFAULT_CONFIG.exists() else FALLBACK_CONFIG,
                        help="training config (default %(default)s)")
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="config overrides applied before the benchmark's own (the "
                             "config they give must be valid as it is)")
    parser.add_argument("--seed", type=_seed, default=0)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/train.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    return parser.parse_args(argv)


def benchmark_overrides(base: Config, num_envs: int, iterations: int, repeats: int
                        ) -> list[str]:
    """The overrides that size `base` for `num_envs` envs and this measurement.

    The warm-up is the fewest whole iterations whose staged transitions fill one gradient
    batch; total_env_steps covers the warm-up and every measured call (it only sets the
    beta schedule); the buffer grows to a power of two when one iteration would overflow it.
    """
    sized = dataclasses.replace(base, train=dataclasses.replace(base.train, num_envs=num_envs))
    env_steps = num_envs * sized.train.steps_per_iteration
    added = sized.transitions_added_per_iteration
    warmup_iterations = max(1, -(-sized.replay.batch_size // added))
    overrides = [
        f"train.num_envs={num_envs}",
        f"train.warmup_env_steps={warmup_iterations * env_steps}",
        f"train.total_env_steps={(warmup_iterations + (repeats + 1) * iterations) * env_steps}",
    ]
    if added > sized.replay.capacity:
        overrides.append(f"replay.capacity={1 << (added - 1).bit_length()}")
    return overrides


# ----------------------------------------------------------------------------- the two modes


def _compile(function: Callable, *args: Any, **jit_kwargs: Any) -> tuple[Callable, float]:
    """`jax.jit(function, **jit_kwargs)` compiled ahead of time for `args`, and its seconds."""
    start = time.perf_counter()
    compiled = jax.jit(function, **jit_kwargs).lower(*args).compile()
    return compiled, time.perf_counter() - start


def _split_keys(key: jax.Array) -> tuple[jax.Array, ...]:
    """The four keys of `Trainer.iteration`: next, collect, store, learn."""
    return tuple(jax.random.split(key, 4))


@dataclasses.dataclass(frozen=True)
class Pieces:
    """The compiled pieces of one iteration, for the unfused loop, and their compile times.

    keys(key) -> the four keys; collect(state without replay, key) (state donated);
    store(agent, replay, transitions, key) (replay donated); learn(agent, replay, key,
    iteration) (agent and replay donated; beta from the iteration, as in `Trainer.iteration`).
    """

    keys: Callable
    collect: Callable
    store: Callable
    learn: Callable
    compile_s: dict[str, float]


def compile_fused(trainer: Trainer, state: TrainState, iterations: int
                  ) -> tuple[Callable, float]:
    """`run(state) -> (state, metrics)`: `iterations` iterations in one call, state donated."""
    return _compile(trainer.run_iterations, state, iterations, np.int32(0), static_argnums=1,
                    donate_argnums=0)


def compile_pieces(trainer: Trainer, state: TrainState) -> Pieces:
    """Compile `Trainer.collect`, `store` and `learn` (and the key split) for `state`."""
    key = state.key
    keys, split_s = _compile(_split_keys, key)
    collect_args = (state.replace(replay=None), key, np.int32(0))
    collect, collect_s = _compile(trainer.collect, *collect_args, donate_argnums=0)
    _, transitions, _ = jax.eval_shape(trainer.collect, *collect_args)
    store, store_s = _compile(trainer.store, state.agent, state.replay, transitions, key,
                              donate_argnums=1)

    def learn_at(agent, replay, key, iteration):
        return trainer.learn(agent, replay, key, trainer.beta(iteration),
                             trainer.first_update(iteration))

    learn, learn_s = _compile(learn_at, state.agent, state.replay, key, np.int32(0),
                              donate_argnums=(0, 1))
    return Pieces(keys, collect, store, learn,
                  {"split": split_s, "collect": collect_s, "store": store_s, "learn": learn_s})


def run_unfused(pieces: Pieces, config: Config, state: TrainState, first_iteration: int,
                iterations: int) -> TrainState:
    """`iterations` iterations as a Python loop over `pieces`, mirroring `Trainer.iteration`.

    The loop keeps the iteration count in Python, so it needs no device value to decide
    whether to learn, and never blocks: the caller waits for the returned state.
    """
    learns = config.updates_per_iteration > 0
    for iteration in range(first_iteration, first_iteration + iterations):
        next_key, collect_key, store_key, learn_key = pieces.keys(state.key)
        replay = state.replay
        state, transitions, _ = pieces.collect(state.replace(replay=None), collect_key,
                                               np.int32(iteration))
        replay = pieces.store(state.agent, replay, transitions, store_key)
        agent = state.agent
        since_warmup = iteration - config.warmup_iterations
        if learns and since_warmup >= 0 and since_warmup % config.iterations_per_update == 0:
            agent, replay, _ = pieces.learn(agent, replay, learn_key, np.int32(iteration))
        state = state.replace(agent=agent, replay=replay, key=next_key)
    return state.replace(iteration=np.int32(first_iteration + iterations))


def time_pieces(pieces: Pieces, state: TrainState, iterations: int, repeats: int
                ) -> dict[str, float]:
    """Milliseconds per call of each piece alone: `iterations` chained calls, best of `repeats`.

    Consumes `state` (the calls advance and overwrite it).
    """

    def chain(step: Callable, carry: Any) -> tuple[Any, float]:
        best = np.inf
        for _ in range(repeats):
            start = time.perf_counter()
            for _ in range(iterations):
                carry = step(carry)
            jax.block_until_ready(carry)
            best = min(best, time.perf_counter() - start)
        return carry, best / iterations * 1e3

    ms: dict[str, float] = {}
    _, ms["split"] = chain(lambda k: pieces.keys(k)[0], state.key)
    key = pieces.keys(state.key)[1]  # not a buffer of the (donated) state
    env, transitions, _ = pieces.collect(state.replace(replay=None), key, np.int32(0))
    env, ms["collect"] = chain(lambda e: pieces.collect(e, key, np.int32(0))[0], env)
    replay, ms["store"] = chain(lambda r: pieces.store(env.agent, r, transitions, key),
                                state.replay)
    _, ms["learn"] = chain(lambda c: pieces.learn(*c, key, np.int32(0))[:2], (env.agent, replay))
    return ms


# ----------------------------------------------------------------------------- measuring


def _rates(entry: Row, env_steps: int, num_uavs: int, updates: int, iterations: int) -> None:
    """Add best and median rates (and ms per iteration) from `entry['times_s']`."""
    for name, seconds in (("best", min(entry["times_s"])),
                          ("median", statistics.median(entry["times_s"]))):
        entry[f"env_steps_per_s_{name}"] = env_steps / seconds
        entry[f"agent_steps_per_s_{name}"] = env_steps * num_uavs / seconds
        entry[f"updates_per_s_{name}"] = updates / seconds
        entry[f"ms_per_iteration_{name}"] = seconds / iterations * 1e3


def bench_size(base_path: Path, user_overrides: list[str], num_envs: int, iterations: int,
               repeats: int, seed: int) -> Row:
    """Fused vs unfused at one `num_envs`: compile times, timed calls, rates, their ratio."""
    base = load_config(base_path, user_overrides)
    overrides = benchmark_overrides(base, num_envs, iterations, repeats)
    config = load_config(base_path, [*user_overrides, *overrides])
    trainer = make_trainer(config)
    init = jax.jit(trainer.init)
    key = jax.random.key(seed)
    fused, fused_compile_s = compile_fused(trainer, init(key), iterations)
    pieces = compile_pieces(trainer, init(key))
    runs = {"fused": lambda state, first: fused(state, np.int32(first))[0],
            "unfused": lambda state, first: run_unfused(pieces, config, state, first,
                                                        iterations)}
    states = {name: init(key) for name in runs}
    done = 0
    while done < config.warmup_iterations:  # fill the buffer: every timed iteration learns
        for name, run in runs.items():
            states[name] = jax.block_until_ready(run(states[name], done))
        done += iterations
    times: dict[str, list[float]] = {name: [] for name in runs}
    for repeat in range(repeats):
        for name, run in runs.items():
            start = time.perf_counter()
            states[name] = jax.block_until_ready(run(states[name], done + repeat * iterations))
            times[name].append(time.perf_counter() - start)
    expected = config.updates_before(done + repeats * iterations)
    for name, state in states.items():
        if int(state.agent.update_count) != expected:
            raise RuntimeError(f"{name}: {int(state.agent.update_count)} updates done, "
                               f"expected {expected}")
    row: Row = {"num_envs": num_envs, "num_uavs": config.env.num_uavs,
                "iterations": iterations, "repeats": repeats,
                "steps_per_iteration": config.train.steps_per_iteration,
                "updates_per_iteration": config.updates_per_iteration,
                "batch_size": config.replay.batch_size, "capacity": config.replay.capacity,
                "warmup_iterations": config.warmup_iterations,
                "warmup_calls": done // iterations, "overrides": [*user_overrides, *overrides],
                "fused": {"compile_s": fused_compile_s, "times_s": times["fused"]},
                "unfused": {"compile_s": sum(pieces.compile_s.values()),
                            "compile_parts_s": pieces.compile_s, "times_s": times["unfused"]}}
    env_steps = iterations * num_envs * config.train.steps_per_iteration
    for name in runs:
        _rates(row[name], env_steps, config.env.num_uavs,
               iterations * config.updates_per_iteration, iterations)
    row["ratio_best"] = min(times["unfused"]) / min(times["fused"])
    row["ratio_median"] = statistics.median(times["unfused"]) / statistics.median(times["fused"])
    row["max_abs_actor_param_diff"] = max(
        float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) for a, b in zip(
            jax.tree.leaves(states["fused"].agent.actor_params),
            jax.tree.leaves(states["unfused"].agent.actor_params), strict=True))
    row["piece_ms"] = time_pieces(pieces, states.pop("unfused"), iterations,
                                  min(repeats, PIECE_REPEATS))
    return row


def describe(row: Row) -> str:
    """One progress line for a size."""
    fused, unfused = row["fused"], row["unfused"]
    pieces = ", ".join(f"{name} {ms:.2f}" for name, ms in row["piece_ms"].items())
    return (f"envs={row['num_envs']:<5} fused {_rate(fused['env_steps_per_s_best'])} env-steps/s "
            f"({fused['ms_per_iteration_best']:.2f} ms/iteration), unfused "
            f"{_rate(unfused['env_steps_per_s_best'])} ({unfused['ms_per_iteration_best']:.2f} "
            f"ms) -> {row['ratio_best']:.2f}x; compile {fused['compile_s']:.1f} s / "
            f"{unfused['compile_s']:.1f} s; pieces alone (ms): {pieces}")


# ----------------------------------------------------------------------------- reporting


def markdown_section(report: dict[str, Any]) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    machine, config, rows = report["machine"], report["config"], report["rows"]
    lines = [
        MARKERS[0],
        "## Training throughput",
        "",
        machine_line(machine, config["command"]),
        f"Config: `{config['config']}`.",
        "",
        f"One timed call = {config['iterations']} training iterations (`collect`, `store`, "
        "`learn`), every one of them doing its gradient updates; best of",
        f"{config['repeats']} calls per mode, the two modes alternating. Fused: one compiled "
        "`Trainer.run_iterations` (`lax.scan`), state donated.",
        "Unfused: a Python loop calling the compiled key split, `collect`, `store` and `learn` "
        "of each iteration (donating), blocking only at the end.",
        "Ratio: fused / unfused throughput, best (median) calls. Updates/s: fused. "
        "Compile: ahead-of-time `lower().compile()`, fused / unfused (sum of its pieces).",
        "Both modes end with the same actor parameters up to "
        f"{max(r['max_abs_actor_param_diff'] for r in rows):.2g} (largest absolute "
        f"difference). Per-call times and medians: `{config['out']}`.",
        "",
        "| num_envs | fused env-steps/s | unfused env-steps/s | ratio | fused agent-steps/s "
        "| updates/s | compile (s) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        fused, unfused = r["fused"], r["unfused"]
        lines.append(
            f"| {r['num_envs']} | {_rate(fused['env_steps_per_s_best'])} "
            f"| {_rate(unfused['env_steps_per_s_best'])} "
            f"| {r['ratio_best']:.2f}x ({r['ratio_median']:.2f}x) "
            f"| {_rate(fused['agent_steps_per_s_best'])} | {fused['updates_per_s_best']:.3g} "
            f"| {fused['compile_s']:.1f} / {unfused['compile_s']:.1f} |")
    lines += [
        "",
        "Milliseconds per iteration (best call); the pieces are each timed alone (chained "
        "calls of the compiled piece, dispatch included, best of "
        f"{min(config['repeats'], PIECE_REPEATS)}).",
        "",
        "| num_envs | fused | unfused | unfused - fused | collect | store | learn | key split |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        fused, unfused = r["fused"]["ms_per_iteration_best"], r["unfused"]["ms_per_iteration_best"]
        piece = r["piece_ms"]
        lines.append(f"| {r['num_envs']} | {fused:.2f} | {unfused:.2f} | {unfused - fused:.2f} "
                     f"| {piece['collect']:.2f} | {piece['store']:.2f} | {piece['learn']:.2f} "
                     f"| {piece['split']:.3f} |")
    return "\n".join([*lines, MARKERS[1]]) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, write the JSON report and the Markdown section."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join(["python -m benchmarks.train", shlex.join(argv)]).strip()
    rows = []
    for num_envs in args.num_envs:
        rows.append(bench_size(args.config, args.overrides, num_envs, args.iterations,
                               args.repeats, args.seed))
        print(describe(rows[-1]), flush=True)
    report = {"machine": machine_info(),
              "config": {"config": str(args.config), "overrides": args.overrides,
                         "num_envs": args.num_envs, "iterations": args.iterations,
                         "repeats": args.repeats, "seed": args.seed, "command": command,
                         "out": str(args.out)},
              "rows": rows}
    write_report(report, args.out, args.markdown, markdown_section(report), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
