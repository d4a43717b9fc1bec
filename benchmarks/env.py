"""Environment throughput: uavdef_jax vs its NumPy reference vs JaxMARL's MPE simple_tag.

Run from the repository root: `python -m benchmarks.env` (`--help` for the options).

Every JAX measurement is one jitted `lax.scan` over `--steps` steps of `--num-envs`
vmapped episodes, with random actions drawn inside the scan and every observation and
reward summed into the carry (nothing can be dead-code-eliminated). The first call is
reported as the compile time; the `--repeats` calls after it are timed, each continuing
from the state the previous one returned. At each num_envs every JAX rollout is compiled
first and their timed calls then alternate, so that their ratios share the machine's
noise. The NumPy reference runs the same loop in Python: a size whose one timed call
is estimated (from a short probe) to exceed `NUMPY_BUDGET_S` is skipped, and the
repeats are cut to what fits in that budget.
Results go to a JSON file and to this script's own section of a Markdown file.
"""

from __future__ import annotations

import os

# One XLA CPU device per core, so that the sharded rows can use every core; a single-device
# program still runs on one. Must be set before jax is imported.
os.environ.setdefault(
    "XLA_FLAGS", f"--xla_force_host_platform_device_count={os.cpu_count() or 1}"
)

import argparse
import datetime
import json
import platform
import shlex
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

import uavdef_jax
from uavdef_jax.checks import check_seed
from uavdef_jax.devices import cpu_model
from uavdef_jax.reference import NumpyReferenceEnv, sample_reset_draws, sample_step_draws

# Swarm sizes up to 64 are benchmarks.scaling's (at 1024 envs); this one goes up to 65,536 envs.
DEFAULTS = {"num_envs": [1, 64, 1024, 4096, 16384, 65536], "num_uavs": [5], "steps": 100,
            "repeats": 5}
QUICK = {"num_envs": [4], "num_uavs": [5], "steps": 5, "repeats": 1}
IMPLS = ("ours", "ours_sharded", "numpy", "simple_tag")
# NumPy: skip a size whose one timed call would take longer than this, and cut the repeats
# to what fits in it.
NUMPY_BUDGET_S = 20.0
NUMPY_PROBE_STEPS = 3  # steps of the probe that estimates a NumPy size's time
TAG_ENV_ID = "MPE_simple_tag_v3"
SHARDED_MIN_ENVS = 1024  # below this a batch is too small to split over devices
MARKER_START = "<!-- env-benchmark:start -->"
MARKER_END = "<!-- env-benchmark:end -->"

Row = dict[str, Any]


# ----------------------------------------------------------------------------- arguments


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} is not a positive integer")
    return value


def timed(function: Callable, *args: Any) -> tuple[float, Any]:
    """(seconds, result) of `function(*args)`, timed until its result is ready."""
    start = time.perf_counter()
    result = jax.block_until_ready(function(*args))
    return time.perf_counter() - start, result


def _seed(text: str) -> int:
    """A `--seed` flag: an integer in [0, 2**32) (`uavdef_jax.checks.check_seed`)."""
    try:
        return check_seed(int(text))
    except ValueError as error:
        raise argparse.ArgumentTypeError(str(error)) from None


def parse_args(argv: list[str]) -> argparse.Namespace:
    """Parse the command line; unset sizes come from `QUICK` with `--quick`, else `DEFAULTS`."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.env",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=_positive_int, nargs="+",
                        help=f"batch sizes (default {DEFAULTS['num_envs']})")
    parser.add_argument("--num-uavs", type=_positive_int, nargs="+",
                        help=f"swarm sizes (default {DEFAULTS['num_uavs']})")
    parser.add_argument("--steps", type=_positive_int,
                        help=f"scan length of one timed call (default {DEFAULTS['steps']})")
    parser.add_argument("--repeats", type=_positive_int,
                        help=f"timed calls per size (default {DEFAULTS['repeats']})")
    parser.add_argument("--prng-impl", default=None,
                        help="JAX PRNG impl of the keys ours gets, e.g. rbg, unsafe_rbg, "
                             "philox2x32 (default: JAX's default, threefry2x32)")
    parser.add_argument("--impls", nargs="+", choices=IMPLS, default=list(IMPLS),
                        help="implementations to measure (default all; ours is always "
                             "measured, the others are compared with it)")
    parser.add_argument("--quick", action="store_true",
                        help=f"smoke-test sizes {QUICK} (explicit options still win)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/env.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    args = parser.parse_args(argv)
    for name, value in (QUICK if args.quick else DEFAULTS).items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    for num_uavs in args.num_uavs:
        try:
            uavdef_jax.make_params(num_uavs)
        except ValueError as error:
            parser.error(str(error))
    try:
        args.prng_impl = str(jax.random.key_impl(jax.random.key(0, impl=args.prng_impl)))
    except ValueError as error:
        parser.error(f"--prng-impl: {error}")
    return args


# ----------------------------------------------------------------------------- measuring


def make_rollout(step: Callable, sample_action: Callable, steps: int, jit: bool = True
                 ) -> Callable:
    """`(key, state) -> (key, state, checksum)` running `steps` random-action steps (jitted).

    `sample_action(key)` draws the batch's actions and `step(key, state, action)` advances
    the whole batch, returning `(obs, state, reward)`; the checksum is the sum of every
    leaf of every observation and reward.
    """

    def body(carry, _):
        key, state, total = carry
        key, action_key, step_key = jax.random.split(key, 3)
        obs, state, reward = step(step_key, state, sample_action(action_key))
        total = total + sum(leaf.sum() for leaf in jax.tree.leaves((obs, reward)))
        return (key, state, total), None

    def rollout(key, state):
        (key, state, total), _ = jax.lax.scan(body, (key, state, jnp.float32(0)), None,
                                              length=steps)
        return key, state, total

    return jax.jit(rollout) if jit else rollout


class TimedRollout:
    """A compiled rollout and the state it continues from; each `call` is one timed run.

    Built by its first call (trace + compile + one run, `compile_s`), with a key of
    `prng_impl` (None: JAX's default impl). `times_s` collects the timed calls and
    `checksum` is the last call's.
    """

    def __init__(self, rollout: Callable, state: Any, prng_impl: str | None = None):
        start = time.perf_counter()
        self.key, self.state, total = jax.block_until_ready(
            rollout(jax.random.key(1, impl=prng_impl), state))
        self.compile_s = time.perf_counter() - start
        self.rollout, self.times_s, self.checksum = rollout, [], float(total)

    def call(self) -> None:
        start = time.perf_counter()
        self.key, self.state, total = jax.block_until_ready(self.rollout(self.key, self.state))
        self.times_s.append(time.perf_counter() - start)
        self.checksum = float(total)


def result_row(impl: str, num_envs: int, num_uavs: int | None, num_agents: int, steps: int,
               **fields: Any) -> Row:
    """One measurement; with `times` it gets best/median env- and agent-steps per second."""
    row = {"impl": impl, "num_envs": num_envs, "num_uavs": num_uavs, "num_agents": num_agents,
           "steps": steps, "status": "ok", **fields}
    if "times_s" in row:
        for name, seconds in (("best", min(row["times_s"])),
                              ("median", statistics.median(row["times_s"]))):
            row[f"env_steps_per_s_{name}"] = num_envs * steps / seconds
            row[f"agent_steps_per_s_{name}"] = num_envs * num_agents * steps / seconds
    return row


# A compiled rollout and the fields of its result row; or, where it cannot run, its row.
Prepared = tuple[TimedRollout, Row]


def prepare_ours(num_envs: int, num_uavs: int, steps: int,
                 prng_impl: str | None = None) -> Prepared:
    """uavdef_jax: vmapped `env.step`, actions uniform in the action space, one device.

    Every key (reset, rollout, per-env step keys) is of `prng_impl` (None: JAX's default).
    """
    env, params = uavdef_jax.make(num_uavs)
    rollout = make_rollout(*_ours_step_and_actions(env, params, num_envs), steps)
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    _, state = reset(jax.random.split(jax.random.key(0, impl=prng_impl), num_envs), params)
    return (TimedRollout(rollout, state, prng_impl),
            {"impl": "ours", "num_envs": num_envs, "num_uavs": num_uavs,
             "num_agents": num_uavs, "steps": steps})


def prepare_ours_sharded(num_envs: int, num_uavs: int, steps: int,
                         prng_impl: str | None = None) -> Prepared | Row:
    """The same rollout with the envs split over every CPU device (one per core).

    Each device runs `num_envs / devices` envs with its own key stream; nothing is
    exchanged between devices inside the scan.
    """
    devices = jax.devices()
    env, params = uavdef_jax.make(num_uavs)
    impl = "ours_sharded"
    if len(devices) < 2 or num_envs % len(devices):
        return result_row(impl, num_envs, num_uavs, num_uavs, steps, status="skipped",
                          reason=f"needs >= 2 devices dividing num_envs ({len(devices)} here)")
    local = make_rollout(*_ours_step_and_actions(env, params, num_envs // len(devices)), steps,
                         jit=False)

    def per_device(key, state):
        _, state, total = local(jax.random.fold_in(key, jax.lax.axis_index("envs")), state)
        return state, jax.lax.psum(total, "envs")

    mesh = Mesh(devices, ("envs",))
    sharded = jax.shard_map(per_device, mesh=mesh, in_specs=(P(), P("envs")),
                            out_specs=(P("envs"), P()), check_vma=False)

    @jax.jit
    def rollout(key, state):
        key, shard_key = jax.random.split(key)
        return (key, *sharded(shard_key, state))

    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)),
                    out_shardings=NamedSharding(mesh, P("envs")))
    _, state = reset(jax.random.split(jax.random.key(0, impl=prng_impl), num_envs), params)
    return (TimedRollout(rollout, state, prng_impl),
            {"impl": impl, "num_envs": num_envs, "num_uavs": num_uavs, "num_agents": num_uavs,
             "steps": steps, "devices": len(devices)})


def call_alternating(rollouts: list[TimedRollout], repeats: int) -> None:
    """`repeats` rounds of one timed call of each rollout in turn, so that they share the
    machine's noise."""
    for _ in range(repeats):
        for rollout in rollouts:
            rollout.call()


def time_alternating(prepared: list[Prepared], repeats: int) -> list[Row]:
    """`call_alternating` over the prepared rollouts; their result rows."""
    call_alternating([timed for timed, _ in prepared], repeats)
    return [result_row(**fields, compile_s=timed.compile_s, times_s=timed.times_s,
                       checksum=timed.checksum) for timed, fields in prepared]


def bench_ours(num_envs: int, num_uavs: int, steps: int, repeats: int,
               prng_impl: str | None = None) -> Row:
    """`prepare_ours`, timed on its own."""
    return time_alternating([prepare_ours(num_envs, num_uavs, steps, prng_impl)], repeats)[0]


def _ours_step_and_actions(env, params, num_envs: int) -> tuple[Callable, Callable]:
    """`(step, sample_action)` for `make_rollout` over `num_envs` vmapped episodes."""
    high = jnp.asarray(env.action_space(params).high)
    batched_step = jax.vmap(env.step, in_axes=(0, 0, 0, None))

    def sample_action(key):
        return jax.random.uniform(key, (num_envs, *high.shape), minval=-high, maxval=high)

    def step(key, state, action):
        obs, state, reward, *_ = batched_step(jax.random.split(key, num_envs), state, action,
                                              params)
        return obs, state, reward

    return step, sample_action


def bench_numpy(num_envs: int, num_uavs: int, steps: int, repeats: int) -> Row:
    """The NumPy reference in a Python loop, with its own samplers for actions and draws."""
    params = uavdef_jax.make_params(num_uavs)
    env = NumpyReferenceEnv(params)
    rng = np.random.default_rng(0)
    high = np.array([params.accel_tangential_max, params.accel_normal_max])
    _, state = env.reset(sample_reset_draws(rng, num_envs, params))

    def run(state, n):
        total = 0.0
        for _ in range(n):
            action = rng.uniform(-high, high, (num_envs, num_uavs, 2))
            obs, state, reward, *_ = env.step(state, action,
                                              sample_step_draws(rng, num_envs, params))
            total += obs.sum() + reward.sum()
        return state, total

    start = time.perf_counter()
    state, _ = run(state, NUMPY_PROBE_STEPS)
    call_s = (time.perf_counter() - start) / NUMPY_PROBE_STEPS * steps
    if call_s > NUMPY_BUDGET_S:
        return result_row("numpy", num_envs, num_uavs, num_uavs, steps, status="skipped",
                          estimate_s=call_s,
                          reason=f"one {steps}-step call estimated at {call_s:.0f} s "
                                 f"> {NUMPY_BUDGET_S:.0f} s (probe of {NUMPY_PROBE_STEPS} steps)")
    times = []
    for _ in range(max(1, min(repeats, int(NUMPY_BUDGET_S // call_s)))):
        start = time.perf_counter()
        state, checksum = run(state, steps)
        times.append(time.perf_counter() - start)
    return result_row("numpy", num_envs, num_uavs, num_uavs, steps, times_s=times,
                      checksum=float(checksum))


def prepare_simple_tag(num_envs: int, steps: int) -> Prepared | Row:
    """JaxMARL MPE simple_tag (3 adversaries + 1 good agent), continuous actions."""
    try:
        import jaxmarl
    except ImportError as error:
        return result_row("simple_tag", num_envs, None, 4, steps, status="unavailable",
                          reason=f"jaxmarl not importable ({error}); install the bench extra")
    env = jaxmarl.make(TAG_ENV_ID, action_type="Continuous")
    spaces = {agent: env.action_space(agent) for agent in env.agents}
    batched_step = jax.vmap(env.step)

    def sample_action(key):
        keys = jax.random.split(key, len(spaces))
        return {agent: jax.random.uniform(k, (num_envs, *space.shape), minval=space.low,
                                          maxval=space.high)
                for k, (agent, space) in zip(keys, spaces.items(), strict=True)}

    def step(key, state, action):
        obs, state, reward, _, _ = batched_step(jax.random.split(key, num_envs), state, action)
        return obs, state, reward

    _, state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    return (TimedRollout(make_rollout(step, sample_action, steps), state),
            {"impl": "simple_tag", "num_envs": num_envs, "num_uavs": None,
             "num_agents": env.num_agents, "steps": steps,
             "jaxmarl_version": jaxmarl.__version__})


def run_all(args: argparse.Namespace) -> list[Row]:
    """Every measurement of `args.impls`: simple_tag once per num_envs, the others per
    (num_envs, num_uavs). At each num_envs the JAX rollouts are compiled first, then
    their timed calls alternate; the NumPy reference runs after them."""
    rows: list[Row] = []

    def record(row: Row) -> None:
        rows.append(row)
        print(describe(row), flush=True)

    for num_envs in args.num_envs:
        candidates = []
        if "simple_tag" in args.impls:
            candidates.append(prepare_simple_tag(num_envs, args.steps))
        for num_uavs in args.num_uavs:
            candidates.append(prepare_ours(num_envs, num_uavs, args.steps, args.prng_impl))
            if "ours_sharded" in args.impls and num_envs >= SHARDED_MIN_ENVS:
                candidates.append(prepare_ours_sharded(num_envs, num_uavs, args.steps,
                                                       args.prng_impl))
        prepared = [c for c in candidates if isinstance(c, tuple)]
        for row in [c for c in candidates if not isinstance(c, tuple)]:
            record(row)
        for row in time_alternating(prepared, args.repeats):
            record(row)
        del prepared, candidates  # free this size's states before the next one
        for num_uavs in args.num_uavs if "numpy" in args.impls else ():
            record(bench_numpy(num_envs, num_uavs, args.steps, args.repeats))
    return rows


# ----------------------------------------------------------------------------- reporting


def describe(row: Row) -> str:
    """One progress line for a measurement."""
    size = f"{row['impl']:>10} envs={row['num_envs']:<6} uavs={row['num_uavs'] or '-':<3}"
    if row["status"] != "ok":
        return f"{size} {row['status']}: {row['reason']}"
    compile_s = f", first call {row['compile_s']:.1f} s" if "compile_s" in row else ""
    return (f"{size} {row['agent_steps_per_s_best']:.3g} agent-steps/s best, "
            f"{row['agent_steps_per_s_median']:.3g} median{compile_s}")


def machine_info() -> dict[str, Any]:
    """CPU, core count, Python/JAX versions, JAX backend, devices and their kind, UTC date."""
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "numpy": np.__version__,
            "jax": jax.__version__, "backend": jax.default_backend(),
            "devices": [str(device) for device in jax.devices()],
            "device_kind": jax.devices()[0].device_kind,
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")}


def comparison_rows(rows: list[Row]) -> list[Row]:
    """Per (num_envs, num_uavs): agent-steps/s (best) of each impl and ours' ratios to them."""

    def best(impl, num_envs, num_uavs=None):
        for row in rows:
            if (row["impl"], row["num_envs"], row["num_uavs"]) == (impl, num_envs, num_uavs):
                return row.get("agent_steps_per_s_best")
        return None

    table = []
    for row in rows:
        if row["impl"] != "ours":
            continue
        ours = row["agent_steps_per_s_best"]
        numpy_ = best("numpy", row["num_envs"], row["num_uavs"])
        tag = best("simple_tag", row["num_envs"])
        sharded = best("ours_sharded", row["num_envs"], row["num_uavs"])
        table.append({"num_envs": row["num_envs"], "num_uavs": row["num_uavs"], "ours": ours,
                      "ours_sharded": sharded, "numpy": numpy_, "simple_tag": tag,
                      "compile_s": row["compile_s"],
                      "ours_over_simple_tag": ours / tag if tag else None,
                      "ours_over_numpy": ours / numpy_ if numpy_ else None})
    return table


def _rate(value: float | None) -> str:
    """Steps per second with an SI suffix, or a dash when not measured."""
    if value is None:
        return "-"
    for suffix, scale in (("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if value >= scale:
            return f"{value / scale:.3g}{suffix}"
    return f"{value:.3g}"


def _ratio(value: float | None) -> str:
    return "-" if value is None else f"{value:.3g}x"


def markdown_section(report: dict[str, Any]) -> str:
    """This script's BENCHMARKS.md section, markers included."""
    machine, config = report["machine"], report["config"]
    notes = sorted({f"- {row['impl']}: {row['status']} ({row['reason']})"
                    for row in report["measurements"]
                    if row["status"] != "ok" and row["impl"] != "numpy"})
    skipped = sum(row["status"] == "skipped" for row in report["measurements"])
    if skipped:
        notes.append(f"- NumPy '-': {skipped} size(s) skipped, one call was estimated to "
                     f"take over {NUMPY_BUDGET_S:.0f} s (details in the JSON).")
    lines = [
        MARKER_START,
        "## Environment throughput",
        "",
        machine_line(machine, config["command"]),
        "",
        "Agent-steps per second (env-steps/s x agents), best of the timed calls. Each call is one",
        f"jitted, vmapped {config['steps']}-step `lax.scan` rollout with random actions drawn "
        "inside it and",
        f"every observation and reward consumed; {config['repeats']} timed calls follow the "
        "first one (trace + compile + one run). At each num_envs the timed calls of ours, "
        "ours on all cores and simple_tag alternate.",
        "NumPy: the float64 reference `uavdef_jax/reference` in a Python loop, with fewer "
        f"calls where they would exceed {NUMPY_BUDGET_S:.0f} s.",
        f"simple_tag: JaxMARL `{TAG_ENV_ID}` (3 adversaries + 1 good agent, continuous "
        "actions), independent of num_uavs.",
        f"Ours: keys of JAX's `{config['prng_impl']}` PRNG impl (`--prng-impl`).",
        "ours / simple_tag and ours / NumPy compare single-device runs. \"All cores\": the "
        f"envs split over {machine['cores']} XLA CPU devices (one per core) with `shard_map`, "
        f"from {SHARDED_MIN_ENVS} envs up.",
        f"Medians and raw times: `{config['out']}`.",
        "",
        "| num_envs | num_uavs | ours | ours, all cores | NumPy | simple_tag | ours / simple_tag "
        "| ours / NumPy | first call (s) |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    lines += [f"| {r['num_envs']} | {r['num_uavs']} | {_rate(r['ours'])} "
              f"| {_rate(r['ours_sharded'])} | {_rate(r['numpy'])} "
              f"| {_rate(r['simple_tag'])} | {_ratio(r['ours_over_simple_tag'])} "
              f"| {_ratio(r['ours_over_numpy'])} | {r['compile_s']:.1f} |"
              for r in report["table"]]
    return "\n".join(lines + ([""] + notes if notes else []) + [MARKER_END]) + "\n"


def update_markdown(path: Path, section: str,
                    markers: tuple[str, str] = (MARKER_START, MARKER_END)) -> None:
    """Replace the `markers`-delimited section of `path` (or append it); create it if missing."""
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    start, end = text.find(markers[0]), text.find(markers[1])
    if start >= 0 and end > start:
        text = text[:start] + section + text[end + len(markers[1]):].lstrip("\n")
    else:
        text = text.rstrip("\n") + "\n\n" + section
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)


def machine_line(machine: dict, command: str) -> str:
    """The Markdown line naming the machine (its accelerator too), JAX and the command."""
    accelerator = ""
    if machine["backend"] != "cpu":
        accelerator = f", {len(machine['devices'])} x {machine.get('device_kind', '?')}"
    return (f"Machine: {machine['cpu']}, {machine['cores']} cores{accelerator}, JAX "
            f"{machine['jax']} ({machine['backend']}), {machine['date']}. "
            f"Command: `{command}`.")


def write_report(report: dict, out: Path, markdown: Path, section: str,
                 markers: tuple[str, str] = (MARKER_START, MARKER_END)) -> None:
    """Write the JSON report to `out` and its section into the `markdown` file; say so."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=2) + "\n")
    update_markdown(markdown, section, markers)
    print(f"wrote {out} and {markdown}")


def run_benchmark(module: str, argv: list[str] | None, parse_args: Callable,
                  measure: Callable, markdown_section: Callable,
                  markers: tuple[str, str]) -> int:
    """The `main` of a benchmark module: parse `argv` (default: the command line), measure,
    and write the JSON report with the machine's facts and its Markdown section."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join([f"python -m {module}", shlex.join(argv)]).strip()
    report = {"machine": machine_info(), **measure(args)}
    write_report(report, args.out, args.markdown, markdown_section(report, command), markers)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, write the JSON report and the Markdown section."""
    argv = sys.argv[1:] if argv is None else argv
    args = parse_args(argv)
    command = " ".join(["python -m benchmarks.env", shlex.join(argv)]).strip()
    rows = run_all(args)
    report = {"machine": machine_info(),
              "config": {"num_envs": args.num_envs, "num_uavs": args.num_uavs,
                         "steps": args.steps, "repeats": args.repeats, "command": command,
                         "out": str(args.out), "numpy_budget_s": NUMPY_BUDGET_S,
                         "prng_impl": args.prng_impl},
              "measurements": rows, "table": comparison_rows(rows)}
    write_report(report, args.out, args.markdown, markdown_section(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
