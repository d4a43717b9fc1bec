"""Training throughput against the device count: the data-parallel program (`train.num_devices`).

Run from the repository root: `python -m benchmarks.devices` (`--help` for the options).

For every `--num-envs` and every `--devices` count, the config (`--config`, then `--set`
overrides, then `benchmarks.train`'s sizing: a warm-up of one gradient batch, a total
covering the measurement) is compiled as the CLI runner compiles a chunk
(`uavdef_jax.training.runner.chunk_runner`, the state donated), filled past its
warm-up, then timed: `--repeats` calls of `--iterations` iterations for each device
count, the counts alternating so that they share the machine's noise. On a CPU the
script exposes one XLA device per core before JAX starts. Results go to a JSON file and
to this script's own section of a Markdown file.
"""

from __future__ import annotations

from uavdef_jax.devices import start_devices

start_devices()  # one XLA CPU device per core; must run before JAX's first operation

import argparse  # noqa: E402
import shlex  # noqa: E402
import statistics  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

import jax  # noqa: E402

from benchmarks.env import _positive_int, _rate, machine_info, machine_line, write_report  # noqa: E402
from benchmarks.train import DEFAULT_CONFIG, benchmark_overrides  # noqa: E402
from uavdef_jax.config import Config, load_config  # noqa: E402
from uavdef_jax.training.program import make_trainer  # noqa: E402
from uavdef_jax.training.runner import chunk_runner, initial_state  # noqa: E402
from uavdef_jax.training.traced import Hyperparameters  # noqa: E402

DEFAULTS = {"num_envs": [1024, 4096], "devices": [1, 2], "iterations": 50, "repeats": 5}
QUICK = {"num_envs": [8], "devices": [1, 2], "iterations": 2, "repeats": 1}
QUICK_OVERRIDES = ["train.num_envs=8", "agent.actor_hidden=[16]", "agent.critic_hidden=[16]",
                   "replay.capacity=4096", "replay.batch_size=32"]
MARKERS = ("<!-- devices-benchmark:start -->", "<!-- devices-benchmark:end -->")

Row = dict[str, Any]


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--num-envs", type=_positive_int, nargs="+",
                        help=f"batch sizes (default {DEFAULTS['num_envs']})")
    parser.add_argument("--devices", type=_positive_int, nargs="+",
                        help="device counts to compare, at most len(jax.devices()) "
                             f"(default {DEFAULTS['devices']})")
    parser.add_argument("--iterations", type=_positive_int,
                        help=f"iterations per timed call (default {DEFAULTS['iterations']})")
    parser.add_argument("--repeats", type=_positive_int,
                        help=f"timed calls per device count (default {DEFAULTS['repeats']})")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE", help="config overrides")
    parser.add_argument("--quick", action="store_true",
                        help="a seconds-long smoke run: 8 envs, tiny networks, one call each "
                             "(explicit options still win)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/devices.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    args = parser.parse_args(argv)
    for name, value in (QUICK if args.quick else DEFAULTS).items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    if args.quick:
        args.overrides = QUICK_OVERRIDES + args.overrides
    return args


def _config(args: argparse.Namespace, num_envs: int, devices: int) -> Config:
    base = load_config(args.config, args.overrides)
    sizing = benchmark_overrides(base, num_envs, args.iterations, args.repeats)
    return load_config(args.config, [*args.overrides, *sizing, f"train.num_devices={devices}"])


class Measured:
    """One device count at one size: its compiled chunk, its state, its timed calls."""

    def __init__(self, config: Config, iterations: int):
        self.config, self.iterations = config, iterations
        trainer = make_trainer(config)
        state = initial_state(trainer, config.train.seed)
        run = chunk_runner(config, (), batched=False)
        start = time.perf_counter()
        self.run = run.lower(Hyperparameters(), state, iterations).compile()
        self.compile_s = time.perf_counter() - start
        self.state, self.done, self.times_s = state, 0, []
        while self.done < config.warmup_iterations:  # every timed iteration learns
            self.call()

    def call(self) -> float:
        start = time.perf_counter()
        self.state, _ = jax.block_until_ready(self.run(Hyperparameters(), self.state))
        self.done += self.iterations
        return time.perf_counter() - start

    def row(self) -> Row:
        config, best = self.config, min(self.times_s)
        env_steps = self.iterations * config.train.num_envs * config.train.steps_per_iteration
        updates = self.iterations * config.updates_per_iteration
        if int(self.state.agent.update_count) != config.updates_before(self.done):
            raise RuntimeError("the timed calls did not all learn")
        return {"num_devices": config.train.num_devices, "compile_s": self.compile_s,
                "times_s": self.times_s, "env_steps_per_s_best": env_steps / best,
                "updates_per_s_best": updates / best,
                "env_steps_per_s_median": env_steps / statistics.median(self.times_s),
                "ms_per_iteration_best": 1e3 * best / self.iterations}


def bench_size(args: argparse.Namespace, num_envs: int) -> list[Row]:
    """Every device count at `num_envs`, timed calls alternating between the counts."""
    measured = [Measured(_config(args, num_envs, devices), args.iterations)
                for devices in args.devices]
    for _ in range(args.repeats):
        for entry in measured:
            entry.times_s.append(entry.call())
    rows = [entry.row() for entry in measured]
    one = next((row for row in rows if row["num_devices"] == 1), rows[0])
    for row in rows:
        row.update(num_envs=num_envs, speedup_best=one["ms_per_iteration_best"]
                   / row["ms_per_iteration_best"])
    return rows


def markdown_section(report: dict[str, Any]) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    lines = [
        MARKERS[0], "## Training throughput against devices", "",
        machine_line(report["machine"], report["command"]), "",
        f"`{report['config']}`, {report['iterations']} iterations per timed call, best of "
        f"{report['repeats']} calls per device count (the counts alternate). Each device holds "
        "num_envs / D env slots and replay.capacity / D transitions and samples "
        "batch_size / D per update; gradients are averaged over the devices "
        "(docs/scaling.md). On a CPU each device is one XLA CPU device, one per core.", "",
        "| num_envs | devices | env-steps/s | updates/s | ms / iteration | speed-up | "
        "compile (s) |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in report["rows"]:
        lines.append(f"| {row['num_envs']} | {row['num_devices']} | "
                     f"{_rate(row['env_steps_per_s_best'])} | {row['updates_per_s_best']:.0f} | "
                     f"{row['ms_per_iteration_best']:.1f} | {row['speedup_best']:.2f}x | "
                     f"{row['compile_s']:.1f} |")
    lines += ["", "Raw times: `benchmarks/results/devices.json`.", MARKERS[1]]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    if max(args.devices) > len(jax.devices()):
        print(f"benchmarks.devices: error: --devices {max(args.devices)} asks for more than "
              f"the {len(jax.devices())} device(s) JAX sees", file=sys.stderr)
        return 2
    rows = []
    for num_envs in args.num_envs:
        rows += bench_size(args, num_envs)
        for row in rows[-len(args.devices):]:
            print(f"envs={num_envs:<5} devices={row['num_devices']} "
                  f"{_rate(row['env_steps_per_s_best'])} env-steps/s, "
                  f"{row['updates_per_s_best']:.0f} updates/s -> {row['speedup_best']:.2f}x "
                  f"(compile {row['compile_s']:.1f} s)", flush=True)
    report = {"machine": machine_info(), "command": shlex.join(["python", "-m",
                                                                  "benchmarks.devices", *argv]),
              "config": str(args.config), "overrides": args.overrides,
              "iterations": args.iterations, "repeats": args.repeats, "rows": rows}
    write_report(report, args.out, args.markdown, markdown_section(report), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
