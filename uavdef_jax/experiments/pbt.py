"""Population-based training (PBT): populations that move their hyperparameters as they train.

    python train.py --pbt configs/pbt/<name>.yaml [--run-dir runs/<name>] [--resume]

A PBT file names a base config, the traced fields PBT may move and how:

    base: ../hard.yaml               # relative to the PBT file
    set: [train.total_env_steps=4480000]   # overrides of every member (optional)
    population: 8                    # members of each population
    seeds: [0, 1, 2]                 # one independent population per seed
    exploit_every_chunks: 2          # 0: never (a random search trained as one program)
    truncation: 0.25                 # the bottom quarter copies the top quarter
    resample_probability: 0.25       # else perturb: times one of perturb_factors
    perturb_factors: [0.8, 1.25]
    copy_replay: true                # the replay buffer travels with the networks
    eval_episodes: 10000             # fresh greedy episodes per member for the summary
    space:                           # traced fields, as a random sweep's space
      agent.actor_lr: {log_uniform: [3.0e-5, 1.0e-3]}
      agent.noise_sigma_max: {uniform: [0.3, 0.9]}

Member i of the population of seed s trains seed `s * MAX_POPULATION + i` and
starts from the i-th draw of a random sweep over `space` with seed s
(`random: {samples: population, seed: s, space: ...}`), so a random search of
the same file and seed starts from the same settings. All populations train
in one vmapped program with the space's fields traced. After every
`exploit_every_chunks` chunks (and never after the last), inside one compiled
step on device (`uavdef_jax.training.pbt`), each population ranks its members
by greedy success on its selection episodes (the greedy episodes of member
0's seed: the same for every member, disjoint from any evaluation's), and
each of its bottom `floor(truncation * population)` members copies the
networks and optimiser states (and with `copy_replay` the replay buffer) of a
member drawn from its top as many, then perturbs the copied values (resampled
from the space with `resample_probability`, else multiplied by a factor and
clipped to the space).

Writes `<run-dir>/population_<s>/seed_<member seed>/` (complete run dirs:
config.yaml holds the member's latest values, metrics.csv, checkpoints, its
best greedy policy), `pbt.json` (the spec, compared on `--resume`), `pbt.csv`
(every member at the start and at every exploit step: its parent, values and
score), `pbt.png` (the lineage and each field over training) and the summary
(`summary.json`, `summary.csv`): every member's best policy on the same fresh
episodes, each population's best member (named by its greedy success on the
selection episodes alone) and the population's median.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import os
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from uavdef_jax.checks import check_seeds, parse_number, short_repr
from uavdef_jax.config import (
    MAX_EPISODES,
    Config,
    ConfigError,
    apply_overrides,
    computation_dict,
    config_from_dict,
    save_config,
)
from uavdef_jax.evaluation.report import write_json
from uavdef_jax.evaluation.sweep_eval import evaluate_sweep
from uavdef_jax.experiments.sweep import (
    SAFE_NAME,
    SweepError,
    check_spec,
    common_overrides,
    distribution,
    distribution_bounds,
    draw_value,
    read_base,
    read_spec_file,
)
from uavdef_jax.files import write_text_atomically
from uavdef_jax.rundir import (
    CONFIG_FILE,
    RunDirError,
    RunWriteError,
    lock_run_dir,
    path_exists,
    seed_run_dir,
)
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.pbt import (
    CHOICE,
    ExploitPlan,
    FieldRange,
    exploit_and_explore,
)
from uavdef_jax.training.program import make_trainer
from uavdef_jax.training.runner import (
    Member,
    check_devices,
    check_disk,
    checkpoint_bytes,
    chunk_sizes,
    disk_plan,
    format_bytes,
    member_sharding,
    resume_chunk,
    run_members,
    train_state_bytes,
)
from uavdef_jax.training.traced import (
    TRACEABLE_FIELDS,
    Hyperparameters,
    field_value,
    with_values,
)

SPEC_FILE = "pbt.json"
LINEAGE_CSV = "pbt.csv"
LINEAGE_FIGURE = "pbt.png"
SUMMARY_JSON = "summary.json"
SUMMARY_CSV = "summary.csv"
SPEC_KEYS = ("base", "set", "population", "seeds", "exploit_every_chunks", "truncation",
             "resample_probability", "perturb_factors", "copy_replay", "eval_episodes",
             "space")
# Members per population; member seeds are seed * MAX_POPULATION + index, so they never collide.
MAX_POPULATION = 1024
MAX_SEED = 2**32 // MAX_POPULATION
MAX_CORNERS = 4096  # corner configs of the space validated before anything trains
# Traced fields read only when a member's state is made: after an exploit step the copied
# state carries the parent's, so PBT cannot move them.
INIT_ONLY_FIELDS = ("agent.log_std_init",)
MEMORY_FACTOR = 2  # a chunk holds a member's state twice (its input and its output)
POPULATION_DIR = "population_{seed}"


class PBTError(ConfigError):
    """A PBT file or its use is invalid; the message names the key."""


@dataclasses.dataclass(frozen=True)
class PBTSpec:
    """A parsed PBT file: the members' configs, the exploit plan and the summary's episodes."""

    name: str
    population: int
    seeds: tuple[int, ...]
    exploit_every_chunks: int
    plan: ExploitPlan
    eval_episodes: int
    initial: tuple[tuple[Config, ...], ...]  # [seed][member]: each member's first config

    @property
    def fields(self) -> tuple[str, ...]:
        """The traced fields PBT moves (the space's, in `TRACEABLE_FIELDS` order)."""
        names = {field.name for field in self.plan.fields}
        return tuple(name for name in TRACEABLE_FIELDS if name in names)

    def exploit_due(self, chunk: int, num_chunks: int) -> bool:
        """Whether the exploit step runs after `chunk` (never after the last)."""
        return (self.exploit_every_chunks > 0 and chunk < num_chunks
                and chunk % self.exploit_every_chunks == 0)

    def members(self, out: Path, configs: Sequence[Config] | None = None) -> list[Member]:
        """Every member, population-major, with its run dir and selection seed; `configs`
        (population-major) replaces their initial configs (a resume's)."""
        configs = list(configs) if configs is not None else [
            c for population in self.initial for c in population]
        members = []
        for index, config in enumerate(configs):
            seed = self.seeds[index // self.population]
            members.append(Member(config, seed_run_dir(population_dir(out, seed),
                                                       config.train.seed),
                                  selection_seed=member_seed(seed, 0)))
        return members

    def to_json(self) -> dict[str, Any]:
        """What identifies the PBT run on disk (compared on `--resume`)."""
        return {"name": self.name, "population": self.population, "seeds": list(self.seeds),
                "exploit_every_chunks": self.exploit_every_chunks,
                "plan": dataclasses.asdict(self.plan), "eval_episodes": self.eval_episodes,
                "initial": [[computation_dict(c) for c in population]
                            for population in self.initial]}


def member_seed(population_seed: int, index: int) -> int:
    """The training seed of member `index` of the population of `population_seed`."""
    return population_seed * MAX_POPULATION + index


def population_dir(out: Path, seed: int) -> Path:
    """Where the population of `seed` writes its members' run dirs."""
    return out / POPULATION_DIR.format(seed=seed)


def _integer(raw: Mapping[str, Any], key: str, default: int, low: int, high: int) -> int:
    value = raw.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or not low <= value <= high:
        raise PBTError(f"{key}={short_repr(value)} is invalid: expected an integer in "
                       f"[{low}, {high}]")
    return value


def _fraction(raw: Mapping[str, Any], key: str, default: float, low_open: bool) -> float:
    value = raw.get(key, default)
    number = None if isinstance(value, bool) else parse_number(value)
    if number is None or not math.isfinite(number) or not (
            0 < number <= 1 if low_open else 0 <= number <= 1):
        interval = "(0, 1]" if low_open else "[0, 1]"
        raise PBTError(f"{key}={short_repr(value)} is invalid: expected a number in {interval}")
    return float(number)


def _perturb_factors(raw: Any) -> tuple[float, ...]:
    numbers = ([None if isinstance(v, bool) else parse_number(v) for v in raw]
               if isinstance(raw, list) and raw else [None])
    if any(n is None or not math.isfinite(n) or n <= 0 for n in numbers):
        raise PBTError(f"perturb_factors={short_repr(raw)} is invalid: expected a non-empty "
                       f"list of positive numbers")
    return tuple(float(n) for n in numbers)


def _field_range(name: str, spec: Any, base: Config) -> FieldRange:
    """The `FieldRange` of the space entry of `name` (checked against `base`'s field)."""
    if name not in TRACEABLE_FIELDS:
        raise PBTError(f"space.{name} is invalid: PBT moves traced fields only, one of "
                       f"{list(TRACEABLE_FIELDS)}")
    if name in INIT_ONLY_FIELDS:
        raise PBTError(f"space.{name} is invalid: it is read only when a member's state is "
                       f"made, and an exploit step copies the parent's state, so PBT cannot "
                       f"move it (sweep it with train.py --sweep instead)")
    kind, args = distribution(name, spec, "space")
    integer = isinstance(field_value(base, name), int)
    if kind == CHOICE:
        numbers = [None if isinstance(a, bool) else parse_number(a) for a in args]
        if None in numbers or (integer and any(not isinstance(a, int) for a in args)):
            raise PBTError(f"space.{name}.choice={short_repr(args)} is invalid: expected "
                           f"{'integers' if integer else 'numbers'}")
        return FieldRange(name, CHOICE, choices=tuple(numbers), integer=integer)
    if integer:
        raise PBTError(f"space.{name}.{kind} is invalid: {name} is an integer field; give "
                       f"its values as {{choice: [...]}}")
    low, high = distribution_bounds(name, kind, args, "space")
    return FieldRange(name, kind, low=low, high=high)


def _corner_values(field: FieldRange) -> tuple[Any, ...]:
    return field.choices if field.kind == CHOICE else (field.low, field.high)


def _check_corners(raw_base: Mapping[str, Any], fields: Sequence[FieldRange]) -> None:
    """Every corner of the space (each field at its bounds or choices) must be a valid
    config: the configs' constraints are bounds and orderings, so then every point of
    the box is valid and an exploit step can never make an invalid member."""
    corners = math.prod(len(_corner_values(field)) for field in fields)
    if corners > MAX_CORNERS:
        raise PBTError(f"space has {corners} corners (bounds and choices), more than the "
                       f"{MAX_CORNERS} checked before training; move fewer fields or give "
                       f"fewer choices")
    for corner in itertools.product(*(_corner_values(field) for field in fields)):
        overrides = [f"{field.name}={json.dumps(value)}"
                     for field, value in zip(fields, corner, strict=True)]
        try:
            config_from_dict(apply_overrides(raw_base, overrides))
        except ConfigError as error:
            raise PBTError(f"space: the corner {overrides} is not a valid config: {error}; "
                           f"narrow the space") from None


def _initial_configs(raw_base: Mapping[str, Any], space: Mapping[str, Any], population: int,
                     seed: int) -> tuple[Config, ...]:
    """The first configs of the population of `seed`: the draws of a random sweep of
    `population` samples with `seed`, member i training `member_seed(seed, i)`."""
    rng = np.random.default_rng(seed)
    configs = []
    for index in range(population):
        overrides = [f"{name}={json.dumps(draw_value(rng, name, spec, 'space'))}"
                     for name, spec in space.items()]
        overrides.append(f"train.seed={member_seed(seed, index)}")
        configs.append(config_from_dict(apply_overrides(raw_base, overrides)))
    return tuple(configs)


def _check_schedule(base: Config, every: int) -> None:
    """An exploit step needs greedy scores at its chunk and a chunk after it."""
    if not every:
        return
    train = base.train
    if not train.greedy_eval_episodes:
        raise PBTError(f"exploit_every_chunks={every} needs greedy scores, but "
                       f"train.greedy_eval_episodes=0; set it > 0 or exploit_every_chunks: 0")
    if every % train.greedy_eval_every_chunks:
        raise PBTError(f"exploit_every_chunks={every} is invalid: it must be a multiple of "
                       f"train.greedy_eval_every_chunks={train.greedy_eval_every_chunks} (the "
                       f"chunks with greedy scores)")
    chunks = len(chunk_sizes(base))
    if every >= chunks:
        raise PBTError(f"exploit_every_chunks={every} is invalid: the run has {chunks} chunks "
                       f"and no exploit step follows the last, so it must be < {chunks}")


def load_pbt(path: str | Path, overrides: Sequence[str] = (),
             seeds: Sequence[int] | None = None) -> PBTSpec:
    """Parse and validate a PBT file; `overrides` apply to every member (after `set`),
    `seeds` replaces the file's. Every corner of the space is validated as a config."""
    path = Path(path)
    raw = read_spec_file(path, SPEC_KEYS, PBTError, "PBT file")
    common = common_overrides(raw, PBTError)
    try:
        raw_base = apply_overrides(read_base(path, raw, PBTError, "PBT file"),
                                   [*common, *overrides])
        base = config_from_dict(raw_base)
        seeds = check_seeds(list(seeds) if seeds is not None else raw.get("seeds", [0]))
    except ValueError as error:
        raise PBTError(str(error)) from None
    if max(seeds) >= MAX_SEED:
        raise PBTError(f"seeds={list(seeds)} is invalid: a PBT seed must be < {MAX_SEED} "
                       f"(member i of seed s trains seed s x {MAX_POPULATION} + i < 2**32)")
    population = _integer(raw, "population", 8, 1, MAX_POPULATION)
    every = _integer(raw, "exploit_every_chunks", base.train.greedy_eval_every_chunks, 0,
                     2**31 - 1)
    _check_schedule(base, every)
    truncation = _fraction(raw, "truncation", 0.25, low_open=True)
    replaced = math.floor(truncation * population) if every else 0
    if truncation > 0.5:
        raise PBTError(f"truncation={truncation} is invalid: the bottom fraction copies the "
                       f"top one, so it must be <= 0.5")
    if every and population > 1 and replaced == 0:
        raise PBTError(f"truncation={truncation} replaces no member of a population of "
                       f"{population} (floor({truncation} x {population}) = 0); raise it to "
                       f"at least {1 / population:.3g}")
    copy_replay = raw.get("copy_replay", True)
    if not isinstance(copy_replay, bool):
        raise PBTError(f"copy_replay={short_repr(copy_replay)} is invalid: expected true or "
                       f"false")
    if copy_replay and base.agent.kind == "ppo":
        raise PBTError("copy_replay=true is invalid: agent.kind=ppo has no replay buffer; "
                       "set copy_replay: false")
    space = raw.get("space")
    if not isinstance(space, Mapping) or not space:
        raise PBTError(f"space={short_repr(space)} is invalid: expected a mapping of traced "
                       f"config fields to distributions")
    try:
        fields = tuple(_field_range(str(name), spec, base) for name, spec in space.items())
    except SweepError as error:  # a space entry's distribution, as a random sweep's
        raise PBTError(str(error)) from None
    _check_corners(raw_base, fields)
    eval_episodes = _integer(raw, "eval_episodes", base.train.eval_episodes, 1, MAX_EPISODES)
    plan = ExploitPlan(population_size=population, replaced=replaced, fields=fields,
                       resample_probability=_fraction(raw, "resample_probability", 0.25,
                                                      low_open=False),
                       perturb_factors=_perturb_factors(raw.get("perturb_factors", [0.8, 1.25])),
                       copy_replay=copy_replay)
    if not SAFE_NAME.fullmatch(path.stem):
        raise PBTError(f"PBT file name {path.stem!r} is invalid: use letters, digits and "
                       f"._=+- (it names the default run dir)")
    initial = tuple(_initial_configs(raw_base, space, population, seed) for seed in seeds)
    return PBTSpec(name=path.stem, population=population, seeds=seeds,
                   exploit_every_chunks=every, plan=plan, eval_episodes=eval_episodes,
                   initial=initial)


def available_memory(num_devices: int = 1) -> tuple[int, str] | None:
    """Bytes a population may fill and where: the memory limit of the first
    `num_devices` accelerators, or the host's available memory on a CPU (None when
    neither can be read)."""
    devices = jax.local_devices()[:num_devices]
    if devices[0].platform != "cpu":
        limits = [(device.memory_stats() or {}).get("bytes_limit") for device in devices]
        if all(limits):
            return sum(limits), f"{len(devices)} x {devices[0].device_kind}"
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "the host (MemAvailable)"
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "the host"
    except (ValueError, OSError):
        return None


def check_memory(spec: PBTSpec, config: Config, devices: int = 1) -> str:
    """Refuse (`PBTError`, before anything is written) a population whose train states
    cannot fit in memory, naming what to lower; else one line of what it takes."""
    members = spec.population * len(spec.seeds)
    each = train_state_bytes(make_trainer(config))
    need = MEMORY_FACTOR * members * each
    available = available_memory(devices)
    detail = (f"{len(spec.seeds)} population(s) x {spec.population} members x "
              f"{format_bytes(each)} of train state (replay.capacity={config.replay.capacity}, "
              f"train.num_envs={config.train.num_envs}) x {MEMORY_FACTOR}")
    if available is None:
        return f"memory: {detail} = {format_bytes(need)} (the free memory could not be read)"
    free, where = available
    if need > free:
        raise PBTError(f"the population cannot fit in memory: {detail} = {format_bytes(need)}, "
                       f"but {where} has {format_bytes(free)}; lower population, the number "
                       f"of seeds, replay.capacity or train.num_envs (nothing was written)")
    return f"memory: {detail} = {format_bytes(need)} of the {format_bytes(free)} of {where}"


@dataclasses.dataclass
class Lineage:
    """pbt.csv: one row per member at the start (chunk 0) and at every exploit step."""

    path: Path
    fields: tuple[str, ...]
    rows: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    @property
    def columns(self) -> list[str]:
        return ["population", "chunk", "env_steps", "member", "member_seed", "parent",
                "parent_seed", "replaced", "score", *self.fields]

    def add(self, spec: PBTSpec, chunk: int, env_steps: int, members: Sequence[Member],
            parents: Sequence[int], scores: Sequence[float]) -> None:
        """Rows of every member (population-major) after the step of `chunk`."""
        for index, member in enumerate(members):
            seed = spec.seeds[index // spec.population]
            parent = int(parents[index])
            self.rows.append({
                "population": seed, "chunk": chunk, "env_steps": env_steps,
                "member": index % spec.population, "member_seed": member.config.train.seed,
                "parent": parent, "parent_seed": member_seed(seed, parent),
                "replaced": int(parent != index % spec.population),
                "score": float(scores[index]),
                **{name: field_value(member.config, name) for name in self.fields}})

    def write(self) -> None:
        """Replace pbt.csv atomically (a kill leaves the previous file)."""
        table = io.StringIO()
        writer = csv.DictWriter(table, fieldnames=self.columns)
        writer.writeheader()
        writer.writerows(self.rows)
        try:
            write_text_atomically(self.path, table.getvalue())
        except OSError as error:
            raise RunWriteError(f"cannot write {str(self.path)!r}: "
                                f"{error.strerror or error}") from None

    @classmethod
    def read(cls, path: Path, fields: tuple[str, ...], up_to_chunk: int) -> Lineage:
        """The rows of `path` up to `up_to_chunk` (a resume's checkpoint)."""
        try:
            text = path.read_text()
        except OSError as error:
            raise RunDirError(f"--resume: cannot read {str(path)!r}: "
                              f"{error.strerror or error}") from None
        rows = [_typed_row(row) for row in csv.DictReader(io.StringIO(text))]
        return cls(path, fields, [row for row in rows if row["chunk"] <= up_to_chunk])


def _typed_row(row: Mapping[str, str]) -> dict[str, Any]:
    """A pbt.csv row with its numbers back (ints written as ints stay ints)."""
    typed: dict[str, Any] = {}
    for name, text in row.items():
        try:
            typed[name] = int(text)
        except ValueError:
            typed[name] = float(text)
    return typed


def _member_configs(members: Sequence[Member], values: Hyperparameters,
                    replaced: np.ndarray) -> list[Member]:
    """`members` whose `replaced` ones hold their new values of the traced fields (the
    others keep their configs as they were)."""
    return [dataclasses.replace(member, config=with_values(member.config, Hyperparameters({
        name: column[index].item() for name, column in values.values.items()})))
        if replaced[index] else member for index, member in enumerate(members)]


def _exploit_hook(spec: PBTSpec, lineage: Lineage, num_chunks: int, env_steps_per_chunk):
    """The `between_chunks` hook of `run_members`: the exploit step when it is due."""
    seeds = np.asarray(spec.seeds, np.int64)

    def hook(chunk, state, values, members, greedy):
        if not spec.exploit_due(chunk, num_chunks):
            return state, values, members
        state, new_values, result = exploit_and_explore(state, values, greedy, seeds, chunk,
                                                        spec.plan)
        host_values = Hyperparameters({name: np.asarray(column) for name, column in
                                       jax.device_get(new_values).values.items()})
        members = _member_configs(members, host_values, np.asarray(result.replaced))
        lineage.add(spec, chunk, env_steps_per_chunk(chunk), members,
                    np.asarray(result.parents), greedy)
        lineage.write()
        return state, host_values, members

    return hook


def _resumed_members(spec: PBTSpec, out: Path) -> tuple[list[Member], int | None, bool]:
    """The members as their latest common checkpoint left them, that chunk (None: none)
    and whether the run had started (every member's config.yaml written); config.yaml
    is written back from the checkpoint (a kill after an exploit step and before its
    checkpoint leaves it ahead)."""
    members = spec.members(out)
    started = [path_exists(member.run_dir / CONFIG_FILE) for member in members]
    if not any(started):
        return members, None, False
    if not all(started):
        missing = [str(m.run_dir) for m, s in zip(members, started, strict=True) if not s]
        raise RunDirError(f"--resume: the PBT run is only partly started ({missing[:3]} hold "
                          f"no run); remove {str(out)!r} to start it again")
    chunk = resume_chunk(members)
    if chunk is not None:
        configs = [config_from_dict(ckpt.read_meta(ckpt.checkpoint_path(m.run_dir, chunk))
                                    ["config"]) for m in members]
        members = spec.members(out, configs)
    for member in members:
        save_config(member.config, member.run_dir / CONFIG_FILE)
    return members, chunk, True


def check_member_devices(spec: PBTSpec, devices: int) -> None:
    """`devices` must divide the members and the base config must keep each member's env
    slots on one device (`PBTError`, before anything is written)."""
    members = spec.population * len(spec.seeds)
    if devices < 1 or members % devices:
        raise PBTError(f"--devices {devices} cannot spread {len(spec.seeds)} population(s) x "
                       f"{spec.population} members = {members} evenly; give a count that "
                       f"divides {members}")
    if devices > 1 and spec.initial[0][0].train.num_devices > 1:
        raise PBTError("--devices spreads the members over the devices; drop "
                       "train.num_devices (each member's env slots stay on one device)")


def largest_member_devices(spec: PBTSpec, available: int) -> int:
    """`--devices all`: the most devices, up to `available`, that divide the members."""
    members = spec.population * len(spec.seeds)
    return max(d for d in range(1, available + 1) if members % d == 0)


def train_pbt(spec: PBTSpec, out: str | Path, resume: bool = False, progress: bool = True,
              devices: int = 1) -> dict[str, Any]:
    """Train every population in one vmapped program with its exploit steps, the
    members spread over `devices` devices (each member whole on one).

    Before anything is written it checks the devices, the memory and that the
    disk can hold every member's checkpoints. With `resume` it continues from the
    members' latest common checkpoint (their configs, the lineage and the exploit
    draws as they were), holding the lock of `out` while it trains. Returns the
    members' count and the run's chunks.
    """
    out = Path(out)
    base = spec.initial[0][0]
    check_devices(base)
    check_member_devices(spec, devices)
    if devices > 1:
        member_sharding(devices)  # a DeviceError when JAX sees fewer devices
    with lock_run_dir(out):
        memory = check_memory(spec, base, devices)
        members = spec.members(out)
        plan = disk_plan(members, [checkpoint_bytes(make_trainer(base))] * len(members))
        check_disk(plan)
        if progress:
            print(f"pbt {memory}\npbt {plan.describe()}", file=sys.stderr)
        check_spec(out / SPEC_FILE, spec.to_json(), resume, "PBT run", "PBT file")
        started = False
        chunk = None
        if resume:
            members, chunk, started = _resumed_members(spec, out)
        lineage = _lineage(spec, out, members, chunk, started)
        sizes = chunk_sizes(base)
        per_iteration = base.train.num_envs * base.train.steps_per_iteration
        hook = _exploit_hook(spec, lineage, len(sizes),
                             lambda c: sum(sizes[:c]) * per_iteration)
        result = run_members(members, resume=started, progress=progress, traced=spec.fields,
                             between_chunks=hook, run_dir=out, member_devices=devices)
    return {"members": len(members), "chunks": result.chunks}


def _lineage(spec: PBTSpec, out: Path, members: Sequence[Member], chunk: int | None,
             started: bool) -> Lineage:
    """pbt.csv's rows: read back to `chunk` on a resume, else the members' start."""
    path = out / LINEAGE_CSV
    if started and path_exists(path):
        lineage = Lineage.read(path, spec.fields, chunk or 0)
        if lineage.rows:
            lineage.write()
            return lineage
    lineage = Lineage(path, spec.fields)
    initial = spec.members(out)
    lineage.add(spec, 0, 0, initial, [i % spec.population for i in range(len(initial))],
                [math.nan] * len(initial))
    lineage.write()
    return lineage


def summarize_pbt(spec: PBTSpec, out: str | Path, seed: int = 0) -> list[dict[str, Any]]:
    """Every member's best policy on the same `eval_episodes` fresh episodes of `seed`;
    per population its best member (by greedy success on the selection episodes) and
    the median. Writes summary.json, summary.csv and pbt.png; returns one row per
    population."""
    out = Path(out)
    rows, members = [], []
    with lock_run_dir(out):
        for population_seed in spec.seeds:
            result = evaluate_sweep(population_dir(out, population_seed), None,
                                    spec.eval_episodes, seed=seed, baselines=[])
            size = next(iter(result["sizes"].values()))
            fresh = {int(s): v["success_rate"] for s, v in size["seeds"].items()}
            selection = {s: _selection_score(seed_run_dir(population_dir(out, population_seed),
                                                          s)) for s in fresh}
            best = max(fresh, key=lambda s: (selection[s], -s))
            rows.append({"population": population_seed, "best_member_seed": best,
                         "best_selection_success": selection[best],
                         "best_fresh_success": fresh[best],
                         "median_fresh_success": float(np.median(list(fresh.values()))),
                         "max_fresh_success": max(fresh.values()),
                         "episodes": spec.eval_episodes})
            members += [{"population": population_seed, "member_seed": s,
                         "selection_success": selection[s], "fresh_success": fresh[s]}
                        for s in fresh]
        _write_summary(out, spec, seed, rows, members)
    return rows


def _selection_score(run_dir: Path) -> float:
    """A member's best greedy success on its selection episodes (its latest checkpoint's)."""
    path = ckpt.latest_checkpoint(run_dir)
    if path is None:
        raise RunDirError(f"{str(run_dir)!r} holds no checkpoint; train the PBT run first")
    return float(ckpt.read_meta(path)["best_greedy_success"])


def _write_summary(out: Path, spec: PBTSpec, seed: int, rows: list[dict[str, Any]],
                   members: list[dict[str, Any]]) -> None:
    table = io.StringIO()
    writer = csv.DictWriter(table, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    try:
        write_text_atomically(out / SUMMARY_CSV, table.getvalue())
    except OSError as error:
        raise RunWriteError(f"cannot write {str(out / SUMMARY_CSV)!r}: "
                            f"{error.strerror or error}") from None
    write_json(out / SUMMARY_JSON, {"pbt": spec.name, "episode_seed": seed,
                                    "episodes_per_member": spec.eval_episodes,
                                    "populations": rows, "members": members})
    from uavdef_jax.viz.curves import save_figure  # matplotlib, only when a figure is drawn
    from uavdef_jax.viz.results import plot_pbt_lineage

    lineage = Lineage.read(out / LINEAGE_CSV, spec.fields, 2**31)
    try:
        save_figure(plot_pbt_lineage(lineage.rows, spec.fields), out / LINEAGE_FIGURE)
    except OSError as error:
        raise RunWriteError(f"cannot write {str(out / LINEAGE_FIGURE)!r}: "
                            f"{error.strerror or error}") from None


def format_summary(rows: Sequence[Mapping[str, Any]]) -> str:
    """Markdown: per population its best member and the median member on fresh episodes."""
    lines = ["| population | best member (selection) | its selection success | its fresh "
             "success | median fresh success | best fresh success |", "|---|---|---|---|---|---|"]
    for row in rows:
        lines.append(f"| {row['population']} | seed_{row['best_member_seed']} | "
                     f"{row['best_selection_success']:.2%} | {row['best_fresh_success']:.2%} | "
                     f"{row['median_fresh_success']:.2%} | {row['max_fresh_success']:.2%} |")
    return "\n".join(lines)
