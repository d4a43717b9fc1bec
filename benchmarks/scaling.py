"""Scaling: env throughput and compile time against num_uavs, peak memory against capacity.

Run from the repository root: `python -m benchmarks.scaling` (`--help` for the options).

- env throughput: the `benchmarks.env` rollout of uavdef_jax (one device, random actions,
  best of `--env-repeats` calls of `--env-steps` steps) at `--env-num-envs` envs for every
  `--num-uavs`; its first call (trace + compile + one run) is recorded too;
- compile time: `jit(Trainer.run_iterations).lower(state)` (trace) and `.compile()` of
  the training config at `--compile-num-envs` envs for every `--num-uavs`, on an abstract
  state (`jax.eval_shape`, nothing allocated or run);
- peak memory: for every `--capacities` a fresh Python process builds the training state
  at `--rss-num-envs` envs with that `replay.capacity` and runs one chunk (the warm-up
  iterations and one learning iteration, one compiled call); its peak resident set
  (`ru_maxrss`), its RSS before building anything and the replay state's bytes.

Results go to a JSON file and to this script's own section of a Markdown file.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shlex
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np

from benchmarks.env import (
    _positive_int,
    _rate,
    bench_ours,
    machine_info,
    machine_line,
    write_report,
)
from benchmarks.train import benchmark_overrides
from uavdef_jax.config import Config, LearningBudgetWarning, load_config
from uavdef_jax.training.program import make_trainer

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = REPO / "configs" / "default.yaml"
MARKERS = ("<!-- scaling-benchmark:start -->", "<!-- scaling-benchmark:end -->")
DEFAULTS = {"num_uavs": [1, 4, 16, 64], "env_num_envs": 1024, "env_steps": 50,
            "env_repeats": 3, "compile_num_envs": 4096, "rss_num_envs": 1024,
            "capacities": [2**14, 2**17, 2**20, 2**22]}
QUICK = {"num_uavs": [1, 2], "env_num_envs": 4, "env_steps": 3, "env_repeats": 1,
         "compile_num_envs": 4, "rss_num_envs": 4, "capacities": [1024, 4096]}
MIB = 2**20
# Run in the child process of one capacity: prints the JSON of `peak_rss_child(spec)`.
CHILD = ("import json, sys; from benchmarks.scaling import peak_rss_child; "
         "print(json.dumps(peak_rss_child(json.loads(sys.argv[1]))))")

Row = dict[str, Any]


# ----------------------------------------------------------------------------- arguments


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Parse the command line; unset sizes come from `QUICK` with `--quick`, else `DEFAULTS`."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.scaling",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--num-uavs", type=_positive_int, nargs="+",
                        help=f"swarm sizes, 1..64 (default {DEFAULTS['num_uavs']})")
    parser.add_argument("--env-num-envs", type=_positive_int,
                        help=f"envs of the env rollout (default {DEFAULTS['env_num_envs']})")
    parser.add_argument("--env-steps", type=_positive_int,
                        help=f"steps of one timed env call (default {DEFAULTS['env_steps']})")
    parser.add_argument("--env-repeats", type=_positive_int,
                        help=f"timed env calls (default {DEFAULTS['env_repeats']})")
    parser.add_argument("--compile-num-envs", type=_positive_int,
                        help=f"envs of the compiled training program "
                             f"(default {DEFAULTS['compile_num_envs']})")
    parser.add_argument("--rss-num-envs", type=_positive_int,
                        help=f"envs of the memory runs (default {DEFAULTS['rss_num_envs']})")
    parser.add_argument("--capacities", type=_positive_int, nargs="+",
                        help=f"replay capacities (default {DEFAULTS['capacities']})")
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke-test sizes {QUICK} (explicit options still win)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    parser.add_argument("--set", dest="overrides", nargs="+", default=[],
                        metavar="SECTION.KEY=VALUE", help="config overrides")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/scaling.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    args = parser.parse_args(argv)
    for name, value in (QUICK if args.quick else DEFAULTS).items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    return args


def training_config(path: str | Path, overrides: list[str]) -> Config:
    """`load_config`, without the warnings of a budget too short to learn (a measurement)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LearningBudgetWarning)
        return load_config(path, overrides)


# ----------------------------------------------------------------------------- env, compile


def env_row(num_envs: int, num_uavs: int, steps: int, repeats: int) -> Row:
    """Agent-steps/s (best of the timed calls) and first-call seconds of the env rollout."""
    row = bench_ours(num_envs, num_uavs, steps, repeats)
    return {key: row[key] for key in ("num_envs", "num_uavs", "steps", "compile_s",
                                      "agent_steps_per_s_best", "agent_steps_per_s_median")}


def compile_row(path: Path, overrides: list[str], num_envs: int, num_uavs: int) -> Row:
    """Trace and compile seconds of one iteration's `run_iterations` at `num_uavs`.

    The state is abstract (shapes only): nothing is allocated or run.
    """
    config = training_config(path, [*overrides, f"env.num_uavs={num_uavs}",
                                    f"train.num_envs={num_envs}"])
    trainer = make_trainer(config)
    state = jax.eval_shape(trainer.init, jax.random.key(0))
    start = time.perf_counter()
    lowered = jax.jit(trainer.run_iterations, static_argnums=1).lower(state, 1, np.int32(0))
    trace_s = time.perf_counter() - start
    start = time.perf_counter()
    lowered.compile()
    return {"num_envs": num_envs, "num_uavs": num_uavs,
            "updates_per_iteration": config.updates_per_iteration, "trace_s": trace_s,
            "compile_s": time.perf_counter() - start}


# ----------------------------------------------------------------------------- memory


def resident_mib() -> float:
    """This process's resident set now (VmRSS), MiB."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) * 1024 / MIB
    raise RuntimeError("no VmRSS in /proc/self/status")


def peak_rss_child(spec: dict[str, Any]) -> Row:
    """In a fresh process: build the state of `spec`'s config, run one chunk; memory in MiB.

    `spec`: config (path), overrides, num_envs, capacity. The chunk is one compiled
    `run_iterations` call over the warm-up iterations and one learning iteration.
    """
    before = resident_mib()
    base = training_config(spec["config"], [*spec["overrides"],
                                            f"train.num_envs={spec['num_envs']}",
                                            f"replay.capacity={spec['capacity']}"])
    sizing = benchmark_overrides(base, spec["num_envs"], 1, 0)
    config = training_config(spec["config"], [*spec["overrides"],
                                              f"replay.capacity={spec['capacity']}", *sizing])
    trainer = make_trainer(config)
    state = jax.jit(trainer.init)(jax.random.key(0))
    replay_bytes = sum(leaf.nbytes for leaf in jax.tree.leaves(state.replay))
    iterations = config.warmup_iterations + 1
    run = jax.jit(trainer.run_iterations, static_argnums=1, donate_argnums=0)
    state, _ = jax.block_until_ready(run(state, iterations, np.int32(0)))
    if int(state.agent.update_count) != config.updates_per_iteration:
        raise RuntimeError("the chunk did not reach its learning iteration")
    # ru_maxrss is in KiB on Linux
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / MIB
    return {"capacity": spec["capacity"], "num_envs": spec["num_envs"],
            "iterations": iterations, "rss_before_mib": before, "peak_rss_mib": peak,
            "replay_mib": replay_bytes / MIB}


def rss_row(path: Path, overrides: list[str], num_envs: int, capacity: int) -> Row:
    """`peak_rss_child` run in a fresh Python process (so that peaks do not carry over)."""
    spec = {"config": str(path), "overrides": overrides, "num_envs": num_envs,
            "capacity": capacity}
    environment = {**os.environ,
                   "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO),
                                                               os.environ.get("PYTHONPATH")]))}
    result = subprocess.run([sys.executable, "-c", CHILD, json.dumps(spec)], cwd=REPO,
                            env=environment, capture_output=True, text=True, check=False)
    if result.returncode:
        raise RuntimeError(f"the memory run of capacity {capacity} failed:\n{result.stderr}")
    return json.loads(result.stdout.splitlines()[-1])


# ----------------------------------------------------------------------------- reporting


def measure(args: argparse.Namespace) -> dict[str, list[Row]]:
    """Every env, compile and memory row, each printed as it is measured."""
    rows: dict[str, list[Row]] = {"env": [], "compile": [], "rss": []}

    def record(part: str, row: Row) -> None:
        rows[part].append(row)
        print(part, {key: round(value, 3) if isinstance(value, float) else value
                     for key, value in row.items()}, flush=True)

    for num_uavs in args.num_uavs:
        record("env", env_row(args.env_num_envs, num_uavs, args.env_steps, args.env_repeats))
    for num_uavs in args.num_uavs:
        record("compile", compile_row(args.config, args.overrides, args.compile_num_envs,
                                      num_uavs))
    for capacity in args.capacities:
        record("rss", rss_row(args.config, args.overrides, args.rss_num_envs, capacity))
    return rows


def markdown_section(report: dict[str, Any], command: str) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    config, rows = report["config"], report["rows"]
    lines = [
        MARKERS[0],
        "## Scaling with the swarm size and the buffer",
        "",
        machine_line(report["machine"], command),
        "",
        f"Env: the `benchmarks.env` rollout (one device) at {config['env_num_envs']} envs, best "
        f"of {config['env_repeats']} calls of {config['env_steps']} steps; first call = trace "
        f"+ compile + one run. Compile: `run_iterations` of `{Path(config['config']).name}` at "
        f"{config['compile_num_envs']} envs, traced and compiled on an abstract state.",
        "",
        "| num_uavs | env agent-steps/s | env first call (s) | training trace (s) "
        "| training compile (s) | updates / iteration |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for env, compiled in zip(rows["env"], rows["compile"], strict=True):
        lines.append(f"| {env['num_uavs']} | {_rate(env['agent_steps_per_s_best'])} "
                     f"| {env['compile_s']:.1f} | {compiled['trace_s']:.1f} "
                     f"| {compiled['compile_s']:.1f} | {compiled['updates_per_iteration']} |")
    lines += [
        "",
        f"Peak memory: a fresh process per capacity builds the training state at "
        f"{config['rss_num_envs']} envs and runs one chunk (warm-up and one learning "
        "iteration); peak RSS (`ru_maxrss`), RSS before building anything (Python, JAX "
        "imported) and the replay state's own size.",
        "",
        "| capacity | peak RSS (MiB) | RSS before (MiB) | replay state (MiB) |",
        "|---:|---:|---:|---:|",
    ]
    lines += [f"| {r['capacity']} | {r['peak_rss_mib']:.0f} | {r['rss_before_mib']:.0f} "
              f"| {r['replay_mib']:.1f} |" for r in rows["rss"]]
    lines.append(MARKERS[1])
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run every part, write the JSON report and the Markdown section."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join(["python -m benchmarks.scaling", shlex.join(argv)]).strip()
    report = {"machine": machine_info(),
              "config": {"config": str(args.config), "overrides": args.overrides,
                         "num_uavs": args.num_uavs, "env_num_envs": args.env_num_envs,
                         "env_steps": args.env_steps, "env_repeats": args.env_repeats,
                         "compile_num_envs": args.compile_num_envs,
                         "rss_num_envs": args.rss_num_envs, "capacities": args.capacities,
                         "command": command, "out": str(args.out)},
              "rows": measure(args)}
    write_report(report, args.out, args.markdown, markdown_section(report, command), MARKERS)
    return 0


if __name__ == "__main__":
    sys.exit(main())
