"""FLOP utilisation of training: one iteration's FLOPs over its time, against matmul FLOP/s.

Run from the repository root: `python -m benchmarks.flops` (`--help` for the options).

The FLOPs of one training iteration (`Trainer.iteration`) are counted two ways:

- by hand, the matmuls of the networks from their layer sizes (the `Dense` kernels of
  the initialised parameters): the actor forward on every env step collected; per
  gradient update the target actor (on the neighbours' next observations too, with a
  critic of their actions) and target critics, the critics' forward and backward
  (weight and input gradients; no input gradient for the first layer); per actor step
  the actor's forward and backward and the critics' forward and input gradients;
  the staging filter's TD errors when it is on. Twin critics count twice: they run as one
  vmapped network, both computed where only the first is read. Elementwise work
  (activations, LayerNorm, optimisers, the env's physics) is left out.
- with XLA's cost analysis of the compiled pieces (`lower().compile().cost_analysis()`),
  every op included. Cost analysis counts the body of a loop once, so one iteration
  compiled alone undercounts its update scan (recorded: `run_iterations` compiled, whose
  scan body is one iteration, as `iteration_as_compiled`);
  instead the collect cycle, the store and one gradient update are compiled alone and
  multiplied by their counts. The update is compiled with its index static, once for
  each combination of (actor step, target refresh) that the iteration holds, because a
  `lax.cond` on a traced index counts as its costlier branch.

The FLOPs are those of the one-device program whatever `--devices`: with D devices each
does 1/D of the envs and of the batch. The time is the best of `--repeats` calls of the
CLI runner's chunk of `--iterations` iterations (on `--devices` devices) after a warm-up
call that fills the buffer past one batch (every timed iteration does its gradient
updates). The matmul FLOP/s of this machine is measured in the same run:
a chain of float32 [batch, width] x [width, width] matmuls in one jitted `lax.scan` (the
shape of the networks' updates) and a large square one (the peak), each on one device
and split over every device. Utilisation = FLOPs per iteration / seconds per iteration /
matmul FLOP/s. Results go to a JSON file and to this script's own section of a
Markdown file.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import math
import shlex
import sys
import time
import warnings
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh
from jax.sharding import PartitionSpec as P

from benchmarks.env import _positive_int, _rate, _seed, machine_info, machine_line, write_report
from benchmarks.train import benchmark_overrides
from uavdef_jax.config import Config, LearningBudgetWarning, load_config
from uavdef_jax.training.program import Trainer, TrainState, make_trainer, update_keys
from uavdef_jax.training.runner import chunk_runner, initial_state
from uavdef_jax.training.traced import Hyperparameters

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
MARKERS = ("<!-- flops-benchmark:start -->", "<!-- flops-benchmark:end -->")
DEFAULTS = {"num_envs": 4096, "iterations": 3, "repeats": 3, "matmul_width": 256,
            "matmul_square": 2048}
QUICK = {"num_envs": 16, "iterations": 2, "repeats": 1, "matmul_width": 32,
         "matmul_square": 128}
MATMUL_CHAIN = 32  # matmuls per timed call of the representative shape
MATMUL_REPEATS = 5  # timed calls per matmul shape (best of)
UTILISATION_TARGET = 0.5

Row = dict[str, Any]
UpdateKind = tuple[bool, bool]  # (the update steps the actor, it refreshes the targets)


# ----------------------------------------------------------------------------- arguments


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Parse the command line; unset sizes come from `QUICK` with `--quick`, else `DEFAULTS`."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.flops",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=_positive_int,
                        help=f"envs of the training config (default {DEFAULTS['num_envs']})")
    parser.add_argument("--iterations", type=_positive_int,
                        help=f"iterations of one timed call (default {DEFAULTS['iterations']})")
    parser.add_argument("--repeats", type=_positive_int,
                        help=f"timed calls (default {DEFAULTS['repeats']})")
    parser.add_argument("--devices", type=_positive_int, nargs="+", default=[1, 2],
                        help="devices the training runs on (train.num_devices), one row "
                             "each (default 1 2)")
    parser.add_argument("--matmul-width", type=_positive_int,
                        help="width of the representative [batch, w] x [w, w] matmul "
                             f"(default {DEFAULTS['matmul_width']})")
    parser.add_argument("--matmul-square", type=_positive_int,
                        help="size of the peak square matmul "
                             f"(default {DEFAULTS['matmul_square']})")
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke-test sizes {QUICK} (explicit options still win)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE", help="config overrides")
    parser.add_argument("--seed", type=_seed, default=0)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/flops.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    args = parser.parse_args(argv)
    for name, value in (QUICK if args.quick else DEFAULTS).items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    return args


def benchmark_config(path: Path, overrides: list[str], num_envs: int, devices: int,
                     iterations: int, repeats: int) -> Config:
    """The config at `num_envs` (and `devices`), sized by `benchmarks.train` for the timing."""
    sized = [*overrides, f"train.num_envs={num_envs}", f"train.num_devices={devices}"]
    with warnings.catch_warnings():  # a short measurement, not a run meant to learn
        warnings.simplefilter("ignore", LearningBudgetWarning)
        base = load_config(path, sized)
        return load_config(path, [*sized,
                                  *benchmark_overrides(base, num_envs, iterations, repeats)])


# ----------------------------------------------------------------------------- which updates


def iteration_updates(config: Config, iteration: int) -> Counter[UpdateKind]:
    """How many of iteration `iteration`'s gradient updates are of each `UpdateKind`.

    Mirrors `Trainer.iteration` (learning iterations) and `DDPG.update` (the actor steps
    on indices that are multiples of `policy_delay`; the targets refresh after every
    `target_update_period`-th update).
    """
    since_warmup = iteration - config.warmup_iterations
    if since_warmup < 0 or since_warmup % config.iterations_per_update:
        return Counter()
    per_iteration = config.updates_per_iteration
    first = since_warmup // config.iterations_per_update * per_iteration
    agent = config.agent
    return Counter((index % agent.policy_delay == 0,
                    (index + 1) % agent.target_update_period == 0)
                   for index in range(first, first + per_iteration))


def representative_index(kind: UpdateKind, config: Config) -> int:
    """An update index of `kind` (the smallest), to compile that update with it static."""
    agent = config.agent
    for index in range(math.lcm(agent.policy_delay, agent.target_update_period)):
        if (index % agent.policy_delay == 0,
                (index + 1) % agent.target_update_period == 0) == kind:
            return index
    raise ValueError(f"no update index is of kind {kind}")


# ----------------------------------------------------------------------------- by hand


def dense_kernels(params: Any) -> list[tuple[str, tuple[int, ...]]]:
    """(path, shape) of every `Dense` kernel of a parameter tree: [in, out] or [copies, in, out]."""
    flat = jax.tree_util.tree_flatten_with_path(params)[0]
    return [(jax.tree_util.keystr(path), tuple(leaf.shape)) for path, leaf in flat
            if getattr(path[-1], "key", None) == "kernel"]


def forward_flops_per_row(params: Any) -> tuple[int, int]:
    """(matmul FLOPs of one input row through the network, those of its first layer).

    2 in out per layer and per copy (twin critics: a leading axis of 2).
    """
    total = first = 0
    for path, shape in dense_kernels(params):
        copies, (fan_in, fan_out) = math.prod(shape[:-2]), shape[-2:]
        flops = 2 * copies * fan_in * fan_out
        total += flops
        if "Dense_0" in path:
            first += flops
    return total, first


def hand_counts_per_row(trainer: Trainer, state: TrainState) -> dict[str, int]:
    """Matmul FLOPs per row: acting, a critic step, an actor step, a staging TD error.

    `critic_step` and `actor_step` are per sampled transition of a gradient update;
    `act` and `staging_td` per transition collected.
    """
    actor, actor_first = forward_flops_per_row(state.agent.actor_params)
    critics, critics_first = forward_flops_per_row(state.agent.critic_params)
    target_actions = 1 + trainer.agent.num_neighbours  # own and neighbours' next actions
    target = target_actions * actor + critics
    return {
        "act": actor,
        "critic_step": target + critics + critics + (critics - critics_first),
        "actor_step": actor + critics + critics + actor + (actor - actor_first),
        "staging_td": target + critics,
    }


def hand_flops(config: Config, per_row: dict[str, int], iteration: int) -> dict[str, float]:
    """Matmul FLOPs of iteration `iteration`, by part (and their total)."""
    collected = config.transitions_per_iteration
    updates = iteration_updates(config, iteration)
    actor_steps = sum(n for (steps_actor, _), n in updates.items() if steps_actor)
    batch = config.replay.batch_size
    parts = {"act": collected * per_row["act"],
             "staging": collected * per_row["staging_td"] if config.replay.staging else 0,
             "critic_steps": sum(updates.values()) * batch * per_row["critic_step"],
             "actor_steps": actor_steps * batch * per_row["actor_step"]}
    return {**parts, "total": sum(parts.values())}


# ----------------------------------------------------------------------------- with XLA


def compiled_flops(compiled: Any) -> float:
    """The FLOPs XLA's cost analysis counts in a compiled program."""
    analysis = compiled.cost_analysis()
    if isinstance(analysis, list):  # older JAX: one dict per program
        analysis = analysis[0]
    return float(analysis["flops"])


def xla_flops(function: Callable, *args: Any) -> float:
    """The FLOPs XLA's cost analysis counts in `function` compiled for `args`."""
    return compiled_flops(jax.jit(function).lower(*args).compile())


def single_update(trainer: Trainer, agent_state, replay_state, key: jax.Array,
                  beta: jax.Array, update_index: int):
    """One gradient update as `Trainer.learn` runs it in its scan, with its index static."""
    keys = update_keys(key)
    sample = trainer.replay.sample(replay_state, keys.sample, beta)
    agent_state, td, _ = trainer.agent.update(
        agent_state, sample.experience, sample.weights, keys.target_noise, update_index)
    eps = trainer.config.replay.priority_eps
    return agent_state, trainer.replay.update_priorities(replay_state, sample.indices,
                                                         jnp.abs(td) + eps)


def xla_piece_flops(trainer: Trainer, state: TrainState, kinds: set[UpdateKind]
                    ) -> dict[str, Any]:
    """XLA's FLOPs of one collect cycle, one store and one update of each kind.

    `collect`'s scan body (one cycle) is counted once, so its count is one cycle's.
    """
    config = trainer.config
    key, index = state.key, np.int32(config.warmup_iterations)
    collect_args = (state.replace(replay=None), key, index)
    _, transitions, _ = jax.eval_shape(trainer.collect, *collect_args)
    beta = jnp.float32(config.replay.beta_start)
    updates = {kind: xla_flops(functools.partial(single_update, trainer,
                                                 update_index=representative_index(kind, config)),
                               state.agent, state.replay, key, beta)
               for kind in sorted(kinds)}
    return {"collect_cycle": xla_flops(trainer.collect, *collect_args),
            "store": xla_flops(trainer.store, state.agent, state.replay, transitions, key),
            "updates": updates}


def xla_iteration_flops(config: Config, pieces: dict[str, Any], iteration: int) -> float:
    """XLA's FLOPs of iteration `iteration`: cycles, store and its updates, each counted."""
    updates = iteration_updates(config, iteration)
    return (config.train.steps_per_iteration * pieces["collect_cycle"] + pieces["store"]
            + sum(n * pieces["updates"][kind] for kind, n in updates.items()))


# ----------------------------------------------------------------------------- timing


def warmup_calls(config: Config, iterations: int) -> int:
    """Untimed calls of `iterations` iterations that cover the warm-up iterations."""
    return -(-config.warmup_iterations // iterations)


def compile_run(config: Config, state: TrainState, iterations: int) -> tuple[Any, float]:
    """The CLI runner's chunk of `iterations` iterations compiled (state donated, sharded
    over `train.num_devices`), as `run(state)`, and its compile seconds."""
    start = time.perf_counter()
    runner = chunk_runner(config, (), batched=False)
    compiled = runner.lower(Hyperparameters(), state, iterations).compile()
    seconds = time.perf_counter() - start

    def run(state):
        return compiled(Hyperparameters(), state)

    run.compiled = compiled
    return run, seconds


def time_iterations(run: Callable, config: Config, state: TrainState, iterations: int,
                    repeats: int) -> list[float]:
    """Seconds of each timed call of `run` (`compile_run`'s, `iterations` iterations).

    The `warmup_calls` are untimed; every timed call follows from the state the previous
    one returned (donated).
    """
    times = []
    for call in range(warmup_calls(config, iterations) + repeats):
        start = time.perf_counter()
        state = jax.block_until_ready(run(state)[0])
        if call >= warmup_calls(config, iterations):
            times.append(time.perf_counter() - start)
    return times


def matmul_chain(chain: int) -> Callable:
    """`(x [rows, width], w [width, width]) -> x w^chain` as one `lax.scan` (not jitted)."""

    def run(x, w):
        return jax.lax.scan(lambda carry, _: (carry @ w, None), x, None, length=chain)[0]

    return run


def matmul_rate(rows: int, width: int, chain: int, devices: int, repeats: int) -> float:
    """Best float32 FLOP/s of `chain` chained [rows, width] x [width, width] matmuls.

    With `devices` > 1 every device runs its own chain on its own rows (`shard_map`),
    all at once; the rate is theirs summed.
    """
    local = matmul_chain(chain)
    x = jax.random.normal(jax.random.key(0), (devices * rows, width), jnp.float32)
    w = jax.random.normal(jax.random.key(1), (width, width), jnp.float32) / np.sqrt(width)
    if devices == 1:
        program = jax.jit(local)
    else:
        mesh = Mesh(jax.devices()[:devices], ("devices",))
        program = jax.jit(jax.shard_map(local, mesh=mesh, in_specs=(P("devices"), P()),
                                        out_specs=P("devices")))
    jax.block_until_ready(program(x, w))
    best = np.inf
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(program(x, w))
        best = min(best, time.perf_counter() - start)
    return 2 * devices * rows * width * width * chain / best


def matmul_rates(batch: int, width: int, square: int, devices: int) -> dict[str, float]:
    """FLOP/s of the representative [batch, width] x [width, width] chain and of the square peak."""
    return {"representative": matmul_rate(batch, width, MATMUL_CHAIN, devices, MATMUL_REPEATS),
            "square": matmul_rate(square, square, 1, devices, MATMUL_REPEATS)}


# ----------------------------------------------------------------------------- one row


def measure(config: Config, devices: int, iterations: int, repeats: int, seed: int,
            matmul: dict[int, dict[str, float]]) -> Row:
    """FLOPs (by hand and with XLA), time and utilisation of `config`'s iterations.

    `matmul[devices]` holds this machine's matmul FLOP/s on that many devices.
    """
    # An iteration's FLOPs do not depend on the device count (each device does 1/D of
    # the envs and of the batch): count them on the one-device program.
    one_device = dataclasses.replace(config, train=dataclasses.replace(config.train,
                                                                       num_devices=1))
    trainer = make_trainer(one_device)
    state = jax.jit(trainer.init)(jax.random.key(seed))
    per_row = hand_counts_per_row(trainer, state)
    first_timed = warmup_calls(config, iterations) * iterations
    timed = range(first_timed, first_timed + repeats * iterations)
    kinds = set().union(*(iteration_updates(config, i) for i in timed))
    pieces = xla_piece_flops(trainer, state, kinds)
    start = initial_state(make_trainer(config), seed)
    run, compile_s = compile_run(config, start, iterations)
    # The scan over iterations is counted once: one iteration, its update scan once too
    # (with D > 1 devices, one device's share of them).
    pieces["iteration_as_compiled"] = compiled_flops(run.compiled)
    times = time_iterations(run, config, start, iterations, repeats)
    hand = [hand_flops(config, per_row, i) for i in timed]
    hand_per_iteration = {part: float(np.mean([h[part] for h in hand])) for part in hand[0]}
    xla_per_iteration = float(np.mean([xla_iteration_flops(config, pieces, i) for i in timed]))
    seconds = min(times) / iterations
    achieved = {"hand": hand_per_iteration["total"] / seconds,
                "xla": xla_per_iteration / seconds}
    rates = matmul[devices]
    return {
        "devices": devices, "num_envs": config.train.num_envs, "num_uavs": config.env.num_uavs,
        "updates_per_iteration": config.updates_per_iteration,
        "batch_size": config.replay.batch_size, "iterations": iterations, "repeats": repeats,
        "first_timed_iteration": first_timed, "compile_s": compile_s, "times_s": times,
        "s_per_iteration_best": seconds, "hand_flops_per_row": per_row,
        "hand_flops_per_iteration": hand_per_iteration,
        "xla_flops_pieces": {**pieces, "updates": {
            f"actor_step={a}, target_refresh={r}": flops
            for (a, r), flops in pieces["updates"].items()}},
        "xla_flops_per_iteration": xla_per_iteration,
        "xla_iteration_as_compiled_fraction": pieces["iteration_as_compiled"] / xla_per_iteration,
        "achieved_flops_per_s": achieved, "matmul_flops_per_s": rates,
        "utilisation": {f"{count}_vs_{shape}": achieved[count] / rate
                        for count in achieved for shape, rate in rates.items()},
    }


# ----------------------------------------------------------------------------- reporting


def describe(row: Row) -> str:
    """One progress line for a row."""
    hand, xla = row["hand_flops_per_iteration"]["total"], row["xla_flops_per_iteration"]
    utilisation = row["utilisation"]
    return (f"devices={row['devices']} envs={row['num_envs']}: {hand / 1e9:.3g} GFLOP by hand, "
            f"{xla / 1e9:.3g} with XLA per iteration, {row['s_per_iteration_best'] * 1e3:.1f} "
            f"ms -> {_rate(row['achieved_flops_per_s']['hand'])}FLOP/s; utilisation (hand) "
            f"{utilisation['hand_vs_representative']:.1%} of the representative matmul, "
            f"{utilisation['hand_vs_square']:.1%} of the square peak")


def markdown_section(report: dict[str, Any], command: str) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    config, rows = report["config"], report["rows"]
    lines = [
        MARKERS[0],
        "## FLOP utilisation of training",
        "",
        machine_line(report["machine"], command),
        "",
        f"One iteration of `{Path(config['config']).name}`: its FLOPs over its measured time "
        f"(best of {config['repeats']} calls of {config['iterations']} iterations, every one "
        "doing its gradient updates), against float32 matmul FLOP/s measured in the same run: "
        f"a chain of [{config['batch_size']}, {config['matmul_width']}] x "
        f"[{config['matmul_width']}, {config['matmul_width']}] matmuls (the networks' shape) "
        f"and a {config['matmul_square']}^2 square one (the peak). By hand: the networks' "
        "matmuls from their layer sizes; XLA: cost analysis of one collect cycle, the store and "
        "one update of each kind, times their counts (every op). Target: "
        f"{UTILISATION_TARGET:.0%} (by hand, of the representative matmul).",
        "",
        "| devices | num_envs | updates / iteration | GFLOP / iteration, by hand (XLA) "
        "| ms / iteration | achieved FLOP/s, by hand (XLA) | matmul FLOP/s, representative "
        "(square) | utilisation, by hand (XLA) | of the square peak |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        utilisation, matmul = r["utilisation"], r["matmul_flops_per_s"]
        lines.append(
            f"| {r['devices']} | {r['num_envs']} | {r['updates_per_iteration']} "
            f"| {r['hand_flops_per_iteration']['total'] / 1e9:.3g} "
            f"({r['xla_flops_per_iteration'] / 1e9:.3g}) "
            f"| {r['s_per_iteration_best'] * 1e3:.1f} "
            f"| {_rate(r['achieved_flops_per_s']['hand'])} "
            f"({_rate(r['achieved_flops_per_s']['xla'])}) "
            f"| {_rate(matmul['representative'])} ({_rate(matmul['square'])}) "
            f"| {utilisation['hand_vs_representative']:.1%} "
            f"({utilisation['xla_vs_representative']:.1%}) "
            f"| {utilisation['hand_vs_square']:.1%} |")
    lines += ["", *[f"- {note}" for note in report["notes"]]] if report["notes"] else []
    lines.append(MARKERS[1])
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Measure every `--devices` row, write the JSON report and the Markdown section."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join(["python -m benchmarks.flops", shlex.join(argv)]).strip()
    notes, devices = [], sorted(set(args.devices))
    too_many = [d for d in devices if d > len(jax.devices())]
    if too_many:
        raise SystemExit(f"--devices {too_many}: only {len(jax.devices())} devices here")
    rows = []
    for count in devices:
        config = benchmark_config(args.config, args.overrides, args.num_envs, count,
                                  args.iterations, args.repeats)
        matmul = {count: matmul_rates(config.replay.batch_size, args.matmul_width,
                                      args.matmul_square, count)}
        rows.append(measure(config, count, args.iterations, args.repeats, args.seed, matmul))
        print(describe(rows[-1]), flush=True)
    report = {"machine": machine_info(),
              "config": {"config": str(args.config), "overrides": args.overrides,
                         "num_envs": args.num_envs, "iterations": args.iterations,
                         "repeats": args.repeats, "devices": devices,
                         "batch_size": rows[0]["batch_size"],
                         "matmul_width": args.matmul_width, "matmul_square": args.matmul_square,
                         "matmul_chain": MATMUL_CHAIN, "command": command, "out": str(args.out)},
              "notes": notes, "rows": rows}
    write_report(report, args.out, args.markdown, markdown_section(report, command), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
