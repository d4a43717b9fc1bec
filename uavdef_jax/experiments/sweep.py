"""Hyperparameter sweeps: many variants times seeds, as few compiled programs as possible.

    python train.py --sweep configs/sweeps/<name>.yaml [--run-dir runs/<name>] [--resume]

A sweep file names a base config and its variants, in one of three ways:

    base: ../default.yaml            # relative to the sweep file
    set: [train.total_env_steps=1024000]   # overrides of every variant (optional)
    seeds: [0, 1]
    eval_episodes: 2048              # greedy episodes per seed for the summary (optional)
    grid:                            # every combination of the values
      agent.actor_lr: [1.0e-4, 3.0e-4]
      agent.critic_layer_norm: [true, false]
    # or: random: {samples: 8, seed: 0, space: {agent.actor_lr: {log_uniform: [1.0e-5, 1.0e-3]},
    #              agent.gamma: {uniform: [0.95, 0.995]}, agent.n_step: {choice: [1, 3]}}}
    # or: variants: {base: [], tanh_critic: [agent.critic_output=tanh]}
    #     (a variant may also be {set: [overrides], about: "what it changes"})

Every (variant, seed) is a member that writes a complete run to
`<run-dir>/<variant>/seed_<seed>/`. Members whose configs differ only in
traceable values (`uavdef_jax.training.traced.TRACEABLE_FIELDS`: learning
rates, gamma, noise scales, PER exponents...) and seeds train together in one
vmapped program, with those values traced; each other combination of fields
(layer sizes, n-step, batch size...) is a group compiled on its own. After
training, every variant's best policies play the same fresh episodes and
`summary.csv` (and `summary.json`, `summary.png`) rank the variants by mean
success over seeds, with the t interval over seeds and the pooled Wilson
interval.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import re
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uavdef_jax.checks import (
    check_seed,
    check_seeds,
    float32_problem,
    parse_number,
    short_repr,
)
from uavdef_jax.config import (
    MAX_EPISODES,
    Config,
    ConfigError,
    apply_overrides,
    computation_dict,
    config_from_dict,
    config_to_dict,
    read_yaml,
)
from uavdef_jax.evaluation.report import write_json
from uavdef_jax.evaluation.sweep_eval import evaluate_sweep
from uavdef_jax.files import write_text_atomically
from uavdef_jax.rundir import (
    CONFIG_FILE,
    LOCK_FILE,
    RunDirError,
    RunWriteError,
    lock_run_dir,
    path_exists,
    path_is_dir,
    seed_run_dir,
)
from uavdef_jax.training.checkpoint import latest_checkpoint, read_meta
from uavdef_jax.training.program import make_trainer
from uavdef_jax.training.runner import (
    Member,
    check_devices,
    check_disk,
    checkpoint_bytes,
    chunk_sizes,
    disk_plan,
    run_members,
)
from uavdef_jax.training.traced import static_key

SPEC_FILE = "sweep.json"
SUMMARY_CSV = "summary.csv"
SUMMARY_JSON = "summary.json"
SUMMARY_FIGURE = "summary.png"
SPEC_KEYS = ("base", "set", "seeds", "eval_episodes", "grid", "random", "variants")
DISTRIBUTIONS = ("uniform", "log_uniform", "choice")
# The most members (variants x seeds) of a sweep: 4096 runs, each trained, sized on disk
# and evaluated one by one (the ablation sweep of benchmarks.ablations has 30).
MAX_MEMBERS = 4096
SAFE_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._=+-]*")
# The lines `train.py --sweep` prints after training (benchmarks.ablations reads them).
GROUP_LINE = re.compile(r"^group (\d+): (\d+) members in one program, (\d+) s$", re.M)
SUMMARY_LINE = re.compile(r"^summary: \d+ variants evaluated in (\d+) s$", re.M)


class SweepError(ConfigError):
    """A sweep file or its use is invalid; the message names the key."""


@dataclasses.dataclass(frozen=True)
class Variant:
    """One point of a sweep: its name (a dir name), its overrides, its config and what it
    changes in words (`about`, explicit variants only)."""

    name: str
    overrides: tuple[str, ...]
    config: Config
    about: str = ""


@dataclasses.dataclass(frozen=True)
class Sweep:
    """A parsed sweep file: its variants, the seeds each trains and the summary's episodes."""

    name: str
    variants: tuple[Variant, ...]
    seeds: tuple[int, ...]
    eval_episodes: int
    varied: tuple[str, ...]  # the dotted fields the variants set (the summary's columns)

    def members(self, out: Path) -> list[Member]:
        """Every (variant, seed) with its config and run dir `<out>/<variant>/seed_<seed>`."""
        return [Member(dataclasses.replace(v.config, train=dataclasses.replace(
                    v.config.train, seed=seed)), seed_run_dir(out / v.name, seed))
                for v in self.variants for seed in self.seeds]

    def to_json(self) -> dict[str, Any]:
        """What identifies the sweep on disk (compared on `--resume`)."""
        return {"name": self.name, "seeds": list(self.seeds),
                "eval_episodes": self.eval_episodes,
                "variants": {v.name: {"overrides": list(v.overrides),
                                      "config": computation_dict(v.config)}
                             for v in self.variants}}


def _format_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, (list, tuple)):
        return "-".join(_format_value(v) for v in value)
    return str(value)


def _override(name: str, value: Any) -> str:
    return f"{name}={json.dumps(value)}"


def _check_members(count: int, what: str, seeds: int) -> None:
    """A sweep of `count` variants (`what` says how they are made) x `seeds` seeds must
    have at most `MAX_MEMBERS` members; checked before any variant is made."""
    if count * seeds > MAX_MEMBERS:
        raise SweepError(f"{what} makes {count} variants x {seeds} seed(s) = {count * seeds} "
                         f"members, more than the {MAX_MEMBERS} a sweep may train (each is a "
                         f"run of its own); vary fewer fields or values")


def _grid_points(grid: Any, seeds: int) -> list[tuple[str, list[str], str]]:
    if not isinstance(grid, Mapping) or not grid:
        raise SweepError(f"grid={short_repr(grid)} is invalid: expected a mapping of dotted "
                         f"config fields to lists of values")
    for name, values in grid.items():
        if not isinstance(name, str):
            raise SweepError(f"grid key {short_repr(name)} is invalid: expected a dotted config "
                             f"field such as agent.gamma")
        if not isinstance(values, list) or not values:
            raise SweepError(f"grid.{name}={short_repr(values)} is invalid: expected a "
                             f"non-empty list")
    names = list(grid)
    _check_members(math.prod(len(grid[n]) for n in names),
                   f"grid ({' x '.join(str(len(grid[n])) for n in names)} values)", seeds)
    points = []
    for combination in itertools.product(*(grid[n] for n in names)):
        label = "_".join(f"{n.rsplit('.', 1)[-1]}={_format_value(v)}"
                         for n, v in zip(names, combination, strict=True))
        points.append((label, [_override(n, v) for n, v in
                               zip(names, combination, strict=True)], ""))
    return points


def distribution_bounds(name: str, kind: str, args: list, where: str = "random.space"
                        ) -> tuple[float, float]:
    """The [low, high] of a `uniform` or `log_uniform` distribution: finite float32
    numbers, low < high, and low > 0 for `log_uniform` (numbers as a config's float
    fields take them: "5e-2" is 0.05); errors name `<where>.<name>`."""
    numbers = [parse_number(a) for a in args] if len(args) == 2 else []
    if (len(numbers) != 2 or None in numbers
            or any(float32_problem(number) for number in numbers)
            or not numbers[0] < numbers[1]):
        raise SweepError(f"{where}.{name}.{kind}={short_repr(args)} is invalid: expected "
                         f"[low, high], finite numbers with low < high")
    if kind == "log_uniform" and numbers[0] <= 0:
        raise SweepError(f"{where}.{name}.log_uniform={short_repr(args)} is invalid: "
                         f"the bounds must be > 0")
    return float(numbers[0]), float(numbers[1])


def distribution(name: str, spec: Any, where: str = "random.space") -> tuple[str, list]:
    """The kind (`DISTRIBUTIONS`) and arguments of one entry of a space,
    ``{uniform: [low, high]}``, ``{log_uniform: [low, high]}`` or ``{choice: [values]}``;
    errors name `<where>.<name>`."""
    if not isinstance(spec, Mapping) or len(spec) != 1 or next(iter(spec)) not in DISTRIBUTIONS:
        raise SweepError(f"{where}.{name}={short_repr(spec)} is invalid: expected one of "
                         f"{{uniform: [low, high]}}, {{log_uniform: [low, high]}} or "
                         f"{{choice: [values]}}")
    kind, args = next(iter(spec.items()))
    if not isinstance(args, list) or not args:
        raise SweepError(f"{where}.{name}.{kind}={short_repr(args)} is invalid: "
                         f"expected a list")
    if kind != "choice":
        distribution_bounds(name, kind, args, where)
    return kind, args


def draw_value(rng: np.random.Generator, name: str, spec: Any, where: str = "random.space"
               ) -> Any:
    """One draw of the space entry `spec` of field `name` (see `distribution`)."""
    kind, args = distribution(name, spec, where)
    if kind == "choice":
        return args[int(rng.integers(len(args)))]
    low, high = distribution_bounds(name, kind, args, where)
    if kind == "uniform":
        return float(rng.uniform(low, high))
    return float(math.exp(rng.uniform(math.log(low), math.log(high))))


def _random_points(random: Any, seeds: int) -> list[tuple[str, list[str], str]]:
    if not isinstance(random, Mapping) or set(random) - {"samples", "seed", "space"}:
        raise SweepError(f"random={short_repr(random)} is invalid: expected the keys samples, "
                         f"seed (optional) and space")
    samples, space = random.get("samples"), random.get("space")
    if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
        raise SweepError(f"random.samples={short_repr(samples)} is invalid: expected an "
                         f"integer >= 1")
    _check_members(samples, f"random.samples={samples}", seeds)
    if not isinstance(space, Mapping) or not space:
        raise SweepError(f"random.space={short_repr(space)} is invalid: expected a mapping of "
                         f"dotted config fields to distributions")
    try:
        rng = np.random.default_rng(check_seed(random.get("seed", 0), "random.seed"))
    except ValueError as error:
        raise SweepError(str(error)) from None
    width = len(str(samples - 1))
    return [(f"sample_{index:0{width}d}",
             [_override(name, draw_value(rng, name, spec)) for name, spec in space.items()], "")
            for index in range(samples)]


def _explicit_points(variants: Any, seeds: int) -> list[tuple[str, list[str], str]]:
    if not isinstance(variants, Mapping) or not variants:
        raise SweepError(f"variants={short_repr(variants)} is invalid: expected a mapping of "
                         f"variant names to lists of section.key=value overrides")
    _check_members(len(variants), "variants", seeds)
    points = []
    for name, spec in variants.items():
        about = ""
        overrides = spec if spec is not None else []
        if isinstance(spec, Mapping):
            if set(spec) - {"set", "about"} or not isinstance(spec.get("about", ""), str):
                raise SweepError(f"variants.{name}={short_repr(spec)} is invalid: expected the "
                                 f"keys set (a list of overrides) and about (a description)")
            overrides, about = spec.get("set", []), spec.get("about", "")
        if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
            raise SweepError(f"variants.{name}={short_repr(spec)} is invalid: expected a list "
                             f"of section.key=value strings")
        points.append((str(name), list(overrides), about))
    return points


def _seeds(raw: Any) -> tuple[int, ...]:
    """The seeds of a sweep (its file's `seeds:` or `--seeds`): distinct, in [0, 2**32)."""
    try:
        return check_seeds(raw)
    except ValueError as error:
        raise SweepError(str(error)) from None


def read_spec_file(path: Path, keys: Sequence[str], error: type[ConfigError] = SweepError,
                   what: str = "sweep") -> Mapping[str, Any]:
    """The mapping a sweep (or `what`) file holds, with no key outside `keys`; `error`
    naming the file or the keys otherwise."""
    raw = read_yaml(path, what, error)
    if not isinstance(raw, Mapping):
        raise error(f"{what} {str(path)!r} must be a mapping with keys {list(keys)}")
    unknown = sorted((k for k in raw if k not in keys), key=repr)
    if unknown:
        raise error(f"unknown key(s) {short_repr(unknown, 200)} in {what} {str(path)!r}; "
                    f"known keys: {list(keys)}")
    return raw


def common_overrides(raw: Mapping[str, Any], error: type[ConfigError] = SweepError
                     ) -> list[str]:
    """The file's `set:`, the overrides of every member: a list of section.key=value."""
    common = raw.get("set", [])
    if not isinstance(common, list) or not all(isinstance(o, str) for o in common):
        raise error(f"set={short_repr(common)} is invalid: expected a list of "
                    f"section.key=value")
    return common


def read_base(path: Path, raw: Mapping[str, Any], error: type[ConfigError] = SweepError,
              what: str = "sweep file") -> Mapping[str, Any]:
    """The base config that the file `path` (a sweep's, or `what`) names by its `base:`,
    relative to it, as a mapping of sections; `error` naming the key otherwise."""
    if "base" not in raw or not isinstance(raw["base"], str):
        raise error(f"base={short_repr(raw.get('base'))} is invalid: give the base "
                    f"config's path, relative to the {what}")
    base_path = (path.parent / raw["base"]).resolve()
    try:
        base = read_yaml(base_path, "base config") or {}
    except ConfigError as reason:
        raise error(f"base={short_repr(raw['base'])}: {reason}") from None
    if not isinstance(base, Mapping):
        raise error(f"base={short_repr(raw['base'])}: the base config {str(base_path)!r} "
                    f"must be a mapping of sections, got {short_repr(base)}")
    return base


def load_sweep(path: str | Path, overrides: Sequence[str] = (),
               seeds: Sequence[int] | None = None) -> Sweep:
    """Parse and validate a sweep file; `overrides` apply to every variant (after `set`).

    Every variant's config is validated as `load_config` would (a bad value is
    an error naming the variant and the field); `seeds` replaces the file's.
    The sweep may have at most `MAX_MEMBERS` members (variants x seeds), counted
    before any variant is made.
    """
    path = Path(path)
    raw = read_spec_file(path, SPEC_KEYS)
    kinds = [k for k in ("grid", "random", "variants") if k in raw]
    if len(kinds) != 1:
        raise SweepError(f"sweep {str(path)!r} needs exactly one of grid, random or variants, "
                         f"got {kinds or 'none'}")
    base = read_base(path, raw)
    common = common_overrides(raw)
    seeds = _seeds(list(seeds) if seeds is not None else raw.get("seeds", [0]))
    kind = kinds[0]
    points = {"grid": _grid_points, "random": _random_points,
              "variants": _explicit_points}[kind](raw[kind], len(seeds))
    variants = []
    for name, point, about in points:
        if not SAFE_NAME.fullmatch(name):
            raise SweepError(f"variant name {short_repr(name)} is invalid: use letters, digits "
                             f"and ._=+- (it names a directory)")
        try:
            config = config_from_dict(apply_overrides(base, [*common, *point, *overrides]))
        except ConfigError as error:
            raise SweepError(f"variant {short_repr(name)}: {error}") from None
        variants.append(Variant(name, tuple(point), config, about))
    if len({v.name for v in variants}) != len(variants):
        raise SweepError(f"sweep {str(path)!r} gives two variants the same name")
    eval_episodes = raw.get("eval_episodes", variants[0].config.train.eval_episodes)
    if (isinstance(eval_episodes, bool) or not isinstance(eval_episodes, int)
            or not 1 <= eval_episodes <= MAX_EPISODES):
        raise SweepError(f"eval_episodes={short_repr(eval_episodes)} is invalid: expected an "
                         f"integer in [1, {MAX_EPISODES}]")
    varied = tuple(dict.fromkeys(o.partition("=")[0] for v in variants for o in v.overrides))
    return Sweep(name=path.stem, variants=tuple(variants), seeds=seeds,
                 eval_episodes=eval_episodes, varied=varied)


def group_members(members: Sequence[Member]) -> list[list[Member]]:
    """Members split into groups that can share one program (same `static_key`), in order."""
    groups: dict[str, list[Member]] = {}
    for member in members:
        groups.setdefault(static_key(member.config), []).append(member)
    return list(groups.values())


def _finished(member: Member) -> bool:
    path = latest_checkpoint(member.run_dir)
    return path is not None and read_meta(path).get("chunks") == len(chunk_sizes(member.config))


def _saved_spec(path: Path, what: str) -> Any:
    """The spec (a JSON file) that a `what` saved; RunDirError if it cannot be read or is
    not JSON."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        reason = error.strerror if isinstance(error, OSError) else f"not JSON ({error})"
        raise RunDirError(f"--resume: cannot read the {what} saved in {str(path)!r}: "
                          f"{reason}") from None


def check_spec(path: Path, spec: dict[str, Any], resume: bool, what: str = "sweep",
               given: str = "sweep file") -> None:
    """Save `spec` (what identifies a run of several members, as JSON) at `path` in a dir
    that holds no files yet, or with `resume` check that it equals the one saved there;
    RunDirError naming the dir and what differs otherwise (`what`: the kind of run,
    `given`: the file the user gives)."""
    out = path.parent
    if not resume:
        if path_is_dir(out) and any(p.name != LOCK_FILE for p in out.iterdir()):
            raise RunDirError(f"{str(out)!r} already holds files; pass --resume to continue "
                              f"the {what} or choose another --run-dir (nothing was "
                              f"overwritten)")
        write_json(path, spec)
        return
    if not path_exists(path):
        raise RunDirError(f"--resume: {str(out)!r} holds no {what} ({path.name} missing)")
    if _saved_spec(path, what) != json.loads(json.dumps(spec)):
        raise RunDirError(f"--resume: the {what} differs from the one saved in {str(path)!r}; "
                          f"resume with the same {given}, overrides and seeds")


def train_sweep(sweep: Sweep, out: str | Path, resume: bool = False,
                progress: bool = True) -> list[dict[str, Any]]:
    """Train every member, one vmapped program per group; returns per-group timings.

    With `resume`, finished groups are skipped and the others continue from
    their latest checkpoints (a group never started starts). Before anything is
    written it checks the devices and that the disk can hold every member's
    checkpoints. It holds the lock of `out` (`lock_run_dir`) while it trains.
    """
    out = Path(out)
    groups = group_members(sweep.members(out))
    for group in groups:
        check_devices(group[0].config)
    with lock_run_dir(out):
        return _train_groups(sweep, out, groups, resume, progress)


def _train_groups(sweep: Sweep, out: Path, groups: list[list[Member]], resume: bool,
                  progress: bool) -> list[dict[str, Any]]:
    """`train_sweep` once `out` is locked: the disk check, sweep.json, then each group."""
    plan = disk_plan([member for group in groups for member in group],
                     [checkpoint_bytes(make_trainer(group[0].config))
                      for group in groups for _ in group])
    check_disk(plan)
    if progress:
        print(f"sweep {plan.describe()}", file=sys.stderr)
    check_spec(out / SPEC_FILE, sweep.to_json(), resume)
    timings = []
    for index, group in enumerate(groups):
        if all(_finished(member) for member in group):
            continue
        started = [path_exists(member.run_dir / CONFIG_FILE) for member in group]
        if any(started) and not all(started):
            missing = [str(m.run_dir) for m, s in zip(group, started, strict=True) if not s]
            raise RunDirError(f"--resume: group {index} is only partly started ({missing} "
                              f"hold no run); remove its members' dirs to start it again")
        start = time.perf_counter()
        run_members(group, resume=all(started), progress=progress)
        timings.append({"group": index, "members": len(group),
                        "seconds": time.perf_counter() - start})
    return timings


def summarize_sweep(sweep: Sweep, out: str | Path, seed: int = 0) -> list[dict[str, Any]]:
    """Evaluate every variant's best policies on the same fresh episodes; rank them.

    Each seed's best greedy policy plays `sweep.eval_episodes` episodes (the same
    for every variant, drawn from `seed`) at the variants' swarm size, and the
    intercept heuristic plays them once. Writes `summary.csv` (one row per
    variant, best first), `summary.json` (with the heuristic) and `summary.png`,
    holding the lock of `out` (`lock_run_dir`).
    """
    out = Path(out)
    with lock_run_dir(out):
        rows, heuristic = _evaluate_variants(sweep, out, seed)
        write_summary(out, sweep, seed, rows, heuristic)
    return rows


def _evaluate_variants(sweep: Sweep, out: Path, seed: int
                       ) -> tuple[list[dict[str, Any]], dict[str, Any] | None]:
    """`summarize_sweep`'s ranked rows and the intercept heuristic's summary."""
    rows, heuristic = [], None
    for variant in sweep.variants:
        size = variant.config.env.num_uavs
        result = evaluate_sweep(out / variant.name, [size], sweep.eval_episodes, seed=seed,
                                baselines=["intercept"] if heuristic is None else [])
        if heuristic is None:
            heuristic = result["baselines"][str(size)].get("intercept")
        s = result["sizes"][str(size)]
        config = config_to_dict(variant.config)
        rows.append({
            "variant": variant.name,
            **({"about": variant.about} if any(v.about for v in sweep.variants) else {}),
            **{name: _format_value(config[name.split(".")[0]][name.split(".")[1]])
               for name in sweep.varied if name.count(".") == 1},
            "mean_success": s["mean_success"],
            "t_low": s["t_ci95"][0], "t_high": s["t_ci95"][1],
            "wilson_low": s["pooled"]["success_ci95"][0],
            "wilson_high": s["pooled"]["success_ci95"][1],
            "seed_min": s["seed_min"], "seed_max": s["seed_max"],
            "crash_rate": s["mean_crash_rate"],
            "per_seed": " ".join(f"{v['success_rate']:.4f}" for v in s["seeds"].values()),
            "episodes_per_seed": s["episodes"],
        })
    rows.sort(key=lambda row: -row["mean_success"])
    for rank, row in enumerate(rows, start=1):
        row["rank"] = rank
    return rows, heuristic


def write_summary(out: Path, sweep: Sweep, seed: int, rows: Sequence[Mapping[str, Any]],
                  heuristic: Mapping[str, Any] | None) -> None:
    """Write summary.csv and summary.json atomically (a kill or a full disk leaves the
    previous ones), then summary.png; RunWriteError naming the file that failed."""
    columns = list(dict.fromkeys(["rank", *rows[0]] if rows else ["rank"]))
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=columns)
    writer.writeheader()
    writer.writerows(rows)
    _write_summary_file(out / SUMMARY_CSV, lambda path: write_text_atomically(
        path, table.getvalue()))
    write_json(out / SUMMARY_JSON, {"sweep": sweep.name, "seeds": list(sweep.seeds),
                                    "episodes_per_seed": sweep.eval_episodes,
                                    "episode_seed": seed, "intercept": heuristic,
                                    "variants": list(rows)})
    from uavdef_jax.viz.curves import save_figure  # matplotlib, only when a summary is drawn
    from uavdef_jax.viz.results import plot_sweep_summary

    _write_summary_file(out / SUMMARY_FIGURE, lambda path: save_figure(
        plot_sweep_summary(rows, heuristic), path))


def _write_summary_file(path: Path, write) -> None:
    """`write(path)`, its `OSError` as RunWriteError naming `path` and the reason."""
    try:
        write(path)
    except OSError as error:
        raise RunWriteError(f"cannot write {str(path)!r}: {error.strerror or error}") from None


def format_summary_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown: rank, variant, mean success over seeds [t interval], pooled Wilson, per seed."""
    lines = ["| rank | variant | success, mean over seeds | 95% t interval | pooled 95% Wilson "
             "| per seed | crash rate |", "|---|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(
            f"| {row['rank']} | {row['variant']} | {row['mean_success']:.2%} | "
            f"[{row['t_low']:.2%}, {row['t_high']:.2%}] | "
            f"[{row['wilson_low']:.2%}, {row['wilson_high']:.2%}] | {row['per_seed']} | "
            f"{row['crash_rate']:.2%} |")
    return "\n".join(lines)
