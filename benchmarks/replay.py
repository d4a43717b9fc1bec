"""Replay buffer speed: uavdef_jax.replay's prioritised buffer vs flashbax's, in one run.

Run from the repository root: `python -m benchmarks.replay` (`--help` for the options).

Both buffers hold `2**--capacity-log2` transitions of this project (obs [34], action [2],
reward, next_obs [34], terminated: 72 floats) and are filled before timing. Flashbax's
equivalent of ours is `make_prioritised_item_buffer(add_batches=True, priority_exponent=0.6)`
(independent items, stratified prioritised sampling); its `sample` returns probabilities
only, so its timed sample also computes the importance weights from them, as a trainer would.
Each op is timed two ways, ours and flashbax's interleaved:

- per call: one jitted call (the state donated to `add` and to the priority update), timed
  to `block_until_ready`, `--repeats` calls after warm-up calls. This includes
  JAX's dispatch of the call, measured on its own as a no-op on each state ("dispatch").
- in a loop: one jitted `lax.fori_loop` of `--loop-steps` ops, divided by the steps (a few
  calls): the cost of the op inside a larger jitted program, such as a train step.

Reported: the median and the best of the timed calls (the best is the least disturbed by
other load on the machine); the per-call targets (add and update >= 3x faster than
flashbax, sample no slower) are judged on the medians.

Results go to a JSON file and to this script's own section of a Markdown file.
"""

from __future__ import annotations

import argparse
import shlex
import statistics
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from benchmarks.env import _positive_int, machine_info, timed, write_report
from uavdef_jax.replay import make_prioritised_replay

MARKERS = ("<!-- replay-benchmark:start -->", "<!-- replay-benchmark:end -->")
ALPHA, BETA = 0.6, 0.4
TARGETS = {"add": 3.0, "sample": 1.0, "update": 3.0}  # wanted flashbax / ours, per call
ITEM = {"obs": (34,), "action": (2,), "reward": (), "next_obs": (34,), "terminated": ()}
OPS = ("add", "sample", "update")

Row = dict[str, Any]


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Parse the command line."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.replay",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--capacity-log2", type=_positive_int, default=20,
                        help="buffer capacity 2**N (default 20)")
    parser.add_argument("--add-batch-size", type=_positive_int, default=20480)
    parser.add_argument("--sample-batch-size", type=_positive_int, default=256)
    parser.add_argument("--update-size", type=_positive_int, default=256,
                        help="priorities set per update (default 256)")
    parser.add_argument("--repeats", type=_positive_int, default=50,
                        help="timed calls per op and buffer (default 50)")
    parser.add_argument("--loop-steps", type=_positive_int, default=20,
                        help="ops per timed call of the in-loop measurement (default 20)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/replay.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    args = parser.parse_args(argv)
    if args.add_batch_size > 1 << args.capacity_log2:
        parser.error("--add-batch-size must not exceed the capacity")
    return args


# ----------------------------------------------------------------------------- buffers


class Impl:
    """One buffer under test: jitted per-call and in-loop functions over its state."""

    def __init__(self, name: str, init: Callable, add: Callable, sample: Callable,
                 update: Callable, args: argparse.Namespace):
        steps = args.loop_steps
        self.name = name
        self.init = init
        self.call = {
            "add": jax.jit(add, donate_argnums=0),
            "sample": jax.jit(sample),
            "update": jax.jit(update, donate_argnums=0),
            "dispatch": jax.jit(lambda state: state, donate_argnums=0),
        }

        def add_loop(state, batch):
            return lax.fori_loop(0, steps, lambda _, s: add(s, batch), state)

        def sample_loop(state, keys):
            def body(i, total):
                indices, experience, weights = sample(state, keys[i])
                leaves = jax.tree.leaves(experience)
                return total + weights.sum() + indices.sum() + sum(x.sum() for x in leaves)
            return lax.fori_loop(0, steps, body, jnp.float32(0))

        def update_loop(state, indices, priorities):
            return lax.fori_loop(0, steps, lambda i, s: update(s, indices[i], priorities[i]),
                                 state)

        self.loop = {"add": jax.jit(add_loop, donate_argnums=0), "sample": jax.jit(sample_loop),
                     "update": jax.jit(update_loop, donate_argnums=0)}


def make_ours(args: argparse.Namespace) -> Impl:
    """uavdef_jax.replay.make_prioritised_replay (alpha 0.6, mu 1, b 0)."""
    replay = make_prioritised_replay(1 << args.capacity_log2, args.add_batch_size,
                                     args.sample_batch_size, alpha=ALPHA)

    def sample(state, key):
        out = replay.sample(state, key, BETA)
        return out.indices, out.experience, out.weights

    return Impl("ours", replay.init, replay.add, sample, replay.update_priorities, args)


def make_flashbax(args: argparse.Namespace) -> Impl:
    """flashbax's prioritised item buffer; raises ImportError without the bench extra."""
    import flashbax

    capacity = 1 << args.capacity_log2
    buffer = flashbax.make_prioritised_item_buffer(
        max_length=capacity, min_length=1, sample_batch_size=args.sample_batch_size,
        add_batches=True, priority_exponent=ALPHA, device="cpu")

    def sample(state, key):
        out = buffer.sample(state, key)
        weights = (capacity * out.probabilities) ** -BETA  # the buffer is full
        return out.indices, out.experience, weights / weights.max()

    return Impl("flashbax", buffer.init, buffer.add, sample, buffer.set_priorities, args)


# ----------------------------------------------------------------------------- measuring


def run_all(args: argparse.Namespace) -> tuple[list[Row], dict[str, str]]:
    """Every measurement, and the reason a buffer could not be measured."""
    capacity = 1 << args.capacity_log2
    rng = np.random.default_rng(0)
    example = {name: jnp.zeros(shape, jnp.float32) for name, shape in ITEM.items()}
    batch = {name: jnp.asarray(rng.normal(size=(args.add_batch_size, *shape)), jnp.float32)
             for name, shape in ITEM.items()}
    steps, size = args.loop_steps, args.update_size
    indices = jnp.asarray(rng.integers(0, capacity, (steps, size)), jnp.int32)
    priorities = jnp.asarray(rng.uniform(0.01, 2.0, (steps, size)), jnp.float32)
    keys = jax.random.split(jax.random.key(0), max(args.repeats, steps) + 1)

    impls, unavailable = [make_ours(args)], {}
    try:
        impls.append(make_flashbax(args))
    except ImportError as error:
        unavailable["flashbax"] = f"flashbax not importable ({error}); install the bench extra"
    states = {}
    for impl in impls:  # fill the buffer; the first calls also compile
        state = impl.init(example)
        for _ in range(-(-capacity // args.add_batch_size)):
            state = impl.call["add"](state, batch)
        states[impl.name] = jax.block_until_ready(state)

    def per_call(impl, op, repeat):
        state = states[impl.name]
        if op == "sample":
            seconds, _ = timed(impl.call["sample"], state, keys[repeat])
            return seconds
        call_args = {"add": (batch,), "update": (indices[0], priorities[0]), "dispatch": ()}[op]
        seconds, states[impl.name] = timed(impl.call[op], state, *call_args)
        return seconds

    def in_loop(impl, op):
        state = states[impl.name]
        if op == "sample":
            seconds, _ = timed(impl.loop["sample"], state, keys[:steps])
            return seconds / steps
        call_args = {"add": (batch,), "update": (indices, priorities)}[op]
        seconds, states[impl.name] = timed(impl.loop[op], state, *call_args)
        return seconds / steps

    times = {(impl.name, op, mode): [] for impl in impls for op in (*OPS, "dispatch")
             for mode in ("call", "loop")}
    for op in (*OPS, "dispatch"):
        for _ in range(2):  # warm-up: compiles, also for states coming out of the loop
            for impl in impls:
                per_call(impl, op, 0)
                if op != "dispatch":
                    in_loop(impl, op)
        for repeat in range(args.repeats):
            for impl in impls:
                times[impl.name, op, "call"].append(per_call(impl, op, repeat + 1))
        for _ in range(max(3, args.repeats // 5)):
            for impl in impls:
                if op != "dispatch":
                    times[impl.name, op, "loop"].append(in_loop(impl, op))
    rows = [{"impl": impl, "op": op, "mode": mode, "times_us": [t * 1e6 for t in values],
             "median_us": statistics.median(values) * 1e6, "min_us": min(values) * 1e6}
            for (impl, op, mode), values in times.items() if values]
    return rows, unavailable


# ----------------------------------------------------------------------------- reporting


def comparison_rows(rows: list[Row]) -> list[Row]:
    """Per op: us of ours and flashbax per call and in a loop (median and best of the timed
    calls), and the ratios flashbax / ours of each."""

    def lookup(impl, op, mode, stat):
        for row in rows:
            if (row["impl"], row["op"], row["mode"]) == (impl, op, mode):
                return row[stat]
        return None

    table = []
    for op in (*OPS, "dispatch"):
        entry: Row = {"op": op, "target": TARGETS.get(op)}
        for mode in ("call", "loop"):
            for stat, suffix in (("median_us", ""), ("min_us", "_best")):
                ours, theirs = lookup("ours", op, mode, stat), lookup("flashbax", op, mode, stat)
                entry.update({f"ours_{mode}{suffix}_us": ours,
                              f"flashbax_{mode}{suffix}_us": theirs,
                              f"ratio_{mode}{suffix}": theirs / ours if ours and theirs else None})
        if entry["target"] is not None and entry["ratio_call"] is not None:
            entry["target_met"] = entry["ratio_call"] >= entry["target"]
        table.append(entry)
    return table


def _us(value: float | None) -> str:
    return "-" if value is None else f"{value:.0f}" if value >= 100 else f"{value:.1f}"


def _ratio(value: float | None) -> str:
    return "-" if value is None else f"{value:.2f}x"


def _cells(median: float | None, best: float | None, fmt: Callable) -> str:
    """`median (best)`, or a dash when not measured."""
    return fmt(median) if median is None else f"{fmt(median)} ({fmt(best)})"


def markdown_section(report: dict[str, Any]) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    machine, config = report["machine"], report["config"]
    labels = {"add": f"add {config['add_batch_size']}",
              "sample": f"sample {config['sample_batch_size']}",
              "update": f"update priorities {config['update_size']}",
              "dispatch": "dispatch (no-op)"}
    lines = [
        MARKERS[0],
        "## Replay buffer",
        "",
        f"Machine: {machine['cpu']}, {machine['cores']} cores, JAX {machine['jax']} "
        f"({machine['backend']}), {machine['date']}.",
        f"Command: `{config['command']}`",
        "",
        f"`uavdef_jax.replay.make_prioritised_replay` vs flashbax's prioritised item buffer "
        f"(alpha {ALPHA}), both full with 2**{config['capacity_log2']} transitions of 72 floats.",
        "Microseconds per op, ours and flashbax interleaved:",
        f"- per call: one jitted call, state donated, {config['repeats']} calls; includes the "
        "dispatch of a call, timed alone as a no-op in the last row;",
        f"- in a loop: one jitted `fori_loop` of {config['loop_steps']} ops divided by "
        f"{config['loop_steps']}, the cost inside a larger jitted program (a train step).",
        "",
        "Flashbax's sample also computes the importance weights from its probabilities. "
        "Each cell: median (best) of the timed calls; ratio: flashbax / ours (> 1: ours is "
        "faster).",
        f"Raw times: `{config['out']}`.",
        "",
        "| op | ours, per call | flashbax, per call | ratio | ours, in a loop "
        "| flashbax, in a loop | ratio | target (median, per call) |",
        "|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for row in report["table"]:
        target = "-" if row["target"] is None else f">= {row['target']:g}x"
        if "target_met" in row:
            target += " (met)" if row["target_met"] else " (missed)"
        cells = [_cells(row[f"{name}_{mode}{unit}"], row[f"{name}_{mode}_best{unit}"], fmt)
                 for mode in ("call", "loop")
                 for name, unit, fmt in (("ours", "_us", _us), ("flashbax", "_us", _us),
                                         ("ratio", "", _ratio))]
        lines.append(f"| {labels[row['op']]} | " + " | ".join(cells) + f" | {target} |")
    notes = [f"- {impl}: {reason}" for impl, reason in report["unavailable"].items()]
    return "\n".join(lines + ([""] + notes if notes else []) + [MARKERS[1]]) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, write the JSON report and the Markdown section."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join(["python -m benchmarks.replay", shlex.join(argv)]).strip()
    rows, unavailable = run_all(args)
    report = {"machine": machine_info(),
              "config": {"capacity_log2": args.capacity_log2,
                         "add_batch_size": args.add_batch_size,
                         "sample_batch_size": args.sample_batch_size,
                         "update_size": args.update_size, "repeats": args.repeats,
                         "loop_steps": args.loop_steps, "alpha": ALPHA, "beta": BETA,
                         "command": command, "out": str(args.out)},
              "unavailable": unavailable, "measurements": rows,
              "table": comparison_rows(rows)}
    for row in report["table"]:
        print(f"{row['op']:>9}: ours {_us(row['ours_call_us'])} us/call "
              f"({_us(row['ours_loop_us'])} in a loop), flashbax {_us(row['flashbax_call_us'])} "
              f"({_us(row['flashbax_loop_us'])}), ratio {_ratio(row['ratio_call'])} "
              f"({_ratio(row['ratio_loop'])})", flush=True)
    write_report(report, args.out, args.markdown, markdown_section(report), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
