"""The chunked runner behind `train.py`: the fused iteration, run in jitted chunks.

Each chunk is one call of the compiled `run_iterations` with the state donated;
between chunks the runner hands the chunk's metrics rows to one progress
callback (`metrics.csv`, TensorBoard when tensorboardX is installed, the
progress bar, and the caller's `progress_fn`; `uavdef_jax.training.progress`)
and, every `checkpoint_every_chunks` chunks and at the end, writes a checkpoint.
A resumed run continues from the latest checkpoint and reproduces the metrics
the uninterrupted run would have written.

Before anything is written the runner checks the devices, takes the run dir's lock
(`lock_run_dir`: a second process on the dir is refused), and checks that the run dir
can be written, that a resume finds the checkpoints its metrics.csv says were written,
and that its disk can hold the checkpoints at their peak (`disk_plan`). A write
that fails later (a full disk) stops the run with `RunWriteError`, leaving the
latest complete checkpoint as it was. metrics.csv and config.yaml are fsynced
before each checkpoint is written, so that no checkpoint refers to metrics rows
that a power loss can take back.
"""

from __future__ import annotations

import collections
import contextlib
import dataclasses
import functools
import shutil
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import NamedSharding, PartitionSpec, SingleDeviceSharding
from tqdm import tqdm

from uavdef_jax.checks import check_seeds
from uavdef_jax.config import Config, TrainConfig, config_to_dict, save_config
from uavdef_jax.devices import DATA_AXIS, device_mesh
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.files import fsync_file
from uavdef_jax.rundir import (
    CONFIG_FILE,
    METRICS_FILE,
    RunDirError,
    RunWriteError,
    check_writable,
    lock_run_dir,
    prepare_run_dir,
    seed_run_dir,
)
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.metrics import MetricsLog, chunk_row, parameter_stats
from uavdef_jax.training.program import Trainer, TrainState, iterations_program, make_trainer
from uavdef_jax.training.progress import (
    ProgressFn,
    compose_progress,
    metrics_csv_progress,
    no_progress,
    progress_bar_progress,
    tensorboard_progress,
)
from uavdef_jax.training.sharding import state_shardings
from uavdef_jax.training.traced import (
    Hyperparameters,
    stacked_values,
    static_key,
    swept_fields,
    with_values,
)

GREEDY_EVAL_STREAM = 0x5EED  # folded into the run's seed: greedy episodes differ from training
# Bounds of a checkpoint's size from its arrays' raw bytes: orbax's compression
# grows incompressible data by far less than 1%, and its metadata files and the
# meta JSON (config and checksums) take well under 1 MiB.
COMPRESSION_SLACK = 1.01
METADATA_BYTES = 1 << 20
# Train fields that no compiled program reads (`program_config` sets them to their defaults).
BOOKKEEPING_FIELDS = ("seed", "num_chunks", "checkpoint_every_chunks", "keep_checkpoints",
                      "eval_episodes", "greedy_eval_every_chunks")
DEFAULT_TRAIN = TrainConfig()
PROGRAM_CACHE_SIZE = 32  # compiled programs kept per process (each of every kind)
# Traces of this process's programs by kind ("chunk", "init", "greedy_eval"): each
# program_config and chunk length should add one, however many runs, resumes and seeds.
TRACE_COUNTS: collections.Counter[str] = collections.Counter()


@dataclasses.dataclass(frozen=True)
class RunResult:
    """What a finished `run_training` call leaves behind."""

    run_dir: Path
    state: TrainState
    last_row: dict[str, float]  # the (first seed's) last metrics row; {} if nothing ran
    chunks: int
    seed_rows: list[dict[str, float]] = dataclasses.field(default_factory=list)  # per seed


def chunk_sizes(config: Config) -> list[int]:
    """Iterations of each chunk: ceil(iterations / num_chunks) each, then the remainder."""
    size = -(-config.num_iterations // config.train.num_chunks)
    full, rest = divmod(config.num_iterations, size)
    return [size] * full + ([rest] if rest else [])


def format_bytes(num_bytes: float) -> str:
    """`num_bytes` in decimal units: ``12.3 MB``, ``4.6 GB``."""
    for unit, size in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if num_bytes >= size:
            return f"{num_bytes / size:.1f} {unit}"
    return f"{int(num_bytes)} B"


def checkpoint_bytes(trainer: Trainer) -> tuple[int, int]:
    """Upper bounds in bytes of one checkpoint (the whole `TrainState` with the replay
    buffer, and the policy) and of one best policy of `trainer`'s runs."""
    state, policy = _saved_bytes(program_config(trainer.config))
    policy_bytes = int(COMPRESSION_SLACK * policy) + METADATA_BYTES
    return int(COMPRESSION_SLACK * state) + policy_bytes, policy_bytes


def train_state_bytes(trainer: Trainer) -> int:
    """Bytes of one member's `TrainState` in memory (the replay buffer included)."""
    return _saved_bytes(program_config(trainer.config))[0]


@functools.lru_cache(maxsize=PROGRAM_CACHE_SIZE)
def _saved_bytes(config: Config) -> tuple[int, int]:
    """Bytes of the arrays a checkpoint saves: the train state and the policy."""
    trainer = make_trainer(config)

    def saved_arrays(key):
        state = trainer.init(key)
        return state.replace(key=jax.random.key_data(state.key)), \
            trainer.agent.policy_params(state.agent)

    state, policy = jax.eval_shape(saved_arrays, jax.random.key(0))
    return ckpt.tree_nbytes(state), ckpt.tree_nbytes(policy)


def _existing_ancestor(path: Path) -> Path:
    """The nearest dir at or above `path` that exists (a name the OS refuses is skipped)."""
    path = path.absolute()
    while True:
        with contextlib.suppress(OSError):
            if path.exists():
                return path
        path = path.parent


@dataclasses.dataclass(frozen=True)
class DiskPlan:
    """The disk the checkpoints of some runs take at their peak: `keep_checkpoints`
    kept plus one being written, and the best policy kept plus one being written."""

    need_bytes: int  # at the peak, over all the runs
    used_bytes: int  # what the runs' checkpoints hold already (a resumed run)
    free_bytes: int
    directory: Path  # where free_bytes was measured
    detail: str  # how need_bytes adds up

    @property
    def short_bytes(self) -> int:
        """Bytes missing on the disk (0: it fits)."""
        return max(0, self.need_bytes - self.used_bytes - self.free_bytes)

    def describe(self) -> str:
        """One line for the user: what the checkpoints need and what the disk has."""
        written = (f" ({format_bytes(self.used_bytes)} already written)" if self.used_bytes
                   else "")
        return (f"checkpoints: {self.detail} = at most {format_bytes(self.need_bytes)}"
                f"{written}; {format_bytes(self.free_bytes)} free on the disk of "
                f"{str(self.directory)!r}")


def disk_plan(members: Sequence[Member], sizes: Sequence[tuple[int, int]]) -> DiskPlan:
    """The `DiskPlan` of `members`, `sizes[i]` being member i's `checkpoint_bytes`."""
    needs = [(m.config.train.keep_checkpoints + 1) * size + 2 * best
             for m, (size, best) in zip(members, sizes, strict=True)]
    used = sum(ckpt.disk_bytes(m.run_dir / sub) for m in members
               for sub in (ckpt.CHECKPOINT_DIR, ckpt.BEST_POLICY_DIR))
    directory = _existing_ancestor(members[0].run_dir)
    keeps = {m.config.train.keep_checkpoints for m in members}
    if len(set(sizes)) == 1 and len(keeps) == 1:
        detail = (f"{len(members)} run(s) x ({keeps.pop()} kept + 1 being written) x "
                  f"{format_bytes(sizes[0][0])} (the whole train state with any replay "
                  f"buffer, uncompressed), plus best policies")
    else:
        detail = f"{len(members)} runs of {len(set(sizes))} sizes"
    return DiskPlan(sum(needs), used, shutil.disk_usage(directory).free, directory, detail)


def check_disk(plan: DiskPlan) -> None:
    """Raise `RunDirError` (before anything is written) if `plan` does not fit its disk."""
    if plan.short_bytes:
        raise RunDirError(
            f"not enough disk for the run's checkpoints, {format_bytes(plan.short_bytes)} "
            f"short: {plan.describe()}. Free space, lower train.keep_checkpoints or "
            f"replay.capacity, or choose another --run-dir (nothing was written)")


def _write_config(member: Member) -> None:
    try:
        save_config(member.config, member.run_dir / CONFIG_FILE)
    except OSError as error:
        raise RunWriteError(f"cannot write {str(member.run_dir / CONFIG_FILE)!r}: "
                            f"{error.strerror or error} (nothing else was written)") from None


def _stopped_hint(members: Sequence[Member]) -> str:
    """Where a stopped run stands and how to continue it."""
    latest = ckpt.latest_checkpoint(members[0].run_dir)
    where = (f"the latest complete checkpoint, {str(latest)!r}, is intact" if latest else
             "no checkpoint had been written yet (a resume starts from the beginning)")
    return f"{where}: free disk space (or fix the dir's permissions) and run again with --resume"


@dataclasses.dataclass(frozen=True)
class Member:
    """One member of a vmapped program: its config (seed and traced values), its run dir
    and the seed of its greedy evaluation episodes (None: its own seed; the members of
    a population share one, so that their greedy success ranks them on the same
    episodes)."""

    config: Config
    run_dir: Path
    selection_seed: int | None = None

    @property
    def greedy_seed(self) -> int:
        """The seed of the member's greedy evaluation episodes (`greedy_eval_key`)."""
        return self.config.train.seed if self.selection_seed is None else self.selection_seed


def _members(config: Config, run_dir: Path, seeds: Sequence[int] | None) -> list[Member]:
    if seeds is None:
        return [Member(config, run_dir)]
    try:
        seeds = check_seeds(list(seeds))
    except ValueError as error:
        raise RunDirError(str(error)) from None
    return [Member(dataclasses.replace(config, train=dataclasses.replace(config.train, seed=s)),
                   seed_run_dir(run_dir, s)) for s in seeds]


def _stack(trees: Sequence[Any]) -> Any:
    return jax.tree.map(lambda *leaves: jax.numpy.stack(leaves), *trees)


def _unstack(tree: Any, index: int) -> Any:
    return jax.tree.map(lambda leaf: leaf[index], tree)


def program_config(config: Config) -> Config:
    """`config` with the fields that take no part in the compiled programs (the seed,
    the chunking and the bookkeeping) at their defaults: the key under which a
    program is compiled once and reused by every run, resume and seed of the same
    computation."""
    unused = {name: getattr(DEFAULT_TRAIN, name) for name in BOOKKEEPING_FIELDS}
    return dataclasses.replace(config, train=dataclasses.replace(config.train, **unused))


@functools.lru_cache(maxsize=PROGRAM_CACHE_SIZE)
def _compiled_init(config: Config):
    trainer = make_trainer(config)

    def init(values, key):
        TRACE_COUNTS["init"] += 1
        return make_trainer(with_values(config, values)).init(key)

    if trainer.num_shards == 1:  # committed, as a restored checkpoint is: one executable
        return jax.jit(init, out_shardings=SingleDeviceSharding(jax.devices()[0]))
    shardings = state_shardings(jax.eval_shape(trainer.init, jax.random.key(0)),
                                device_mesh(trainer.num_shards), batched=False)
    return jax.jit(init, out_shardings=shardings)


def initial_state(trainer: Trainer, seed: int,
                  values: Hyperparameters | None = None) -> TrainState:
    """`trainer.init` of `seed`, computed on (and sharded over) the run's devices
    (compiled once per `program_config` and set of traced fields).

    `values` holds one member's scalars of the traced fields, for a member of a
    sweep or population whose config differs from `trainer.config` there (the
    initial log std of PPO is one: each member starts from its own).
    """
    return _compiled_init(program_config(trainer.config))(values or Hyperparameters(),
                                                          jax.random.key(seed))


def _stack_members(trainer: Trainer, states: Sequence[TrainState]) -> TrainState:
    """The members' states stacked on a leading member axis (kept sharded over devices)."""
    if trainer.num_shards == 1:
        return _stack(states)
    shardings = state_shardings(jax.eval_shape(_stack, states),
                                device_mesh(trainer.num_shards), batched=True)
    return jax.jit(_stack, out_shardings=shardings)(states)


def resume_chunk(members: list[Member]) -> int | None:
    """The newest chunk that every member holds a complete checkpoint of.

    None when no member holds one: a run killed before its first checkpoint starts
    again from the start (the metrics rows it wrote are written again, the same).
    Members whose latest checkpoints differ (a kill between two members' saves)
    resume from the newest one they share.
    """
    steps = [set(ckpt.checkpoint_steps(member.run_dir)) for member in members]
    if not any(steps):
        return None
    common = set.intersection(*steps)
    if not common:
        raise ckpt.CheckpointError(
            f"--resume: the seeds hold no checkpoint of the same chunk "
            f"({[str(m.run_dir) for m in members]} hold chunks "
            f"{[sorted(s) for s in steps]}); resume each seed alone with train.py --run-dir")
    return max(common)


FRESH_META = {"chunks": 0, "wall_time_s": 0.0, "best_greedy_success": -1.0}


def last_committed_chunk(config: Config, rows: int) -> int:
    """The newest checkpoint that a run whose metrics.csv holds `rows` rows had
    finished writing for certain (0: none): a checkpoint is written after its
    chunk's row and before the next row."""
    num_chunks = len(chunk_sizes(config))
    return max((chunk for chunk in range(1, rows) if _checkpoint_due(config, chunk, num_chunks)),
               default=0)


def _check_checkpoints_cover(member: Member, rows: int) -> None:
    """Raise `CheckpointError` (nothing changed) if `member`'s checkpoints are older
    than the ones its `rows` metrics rows say were written (deleted, pruned, or a
    checkpoints dir on a disk that is not mounted): a resume would throw away
    the chunks that they record."""
    expected = last_committed_chunk(member.config, rows)
    steps = ckpt.checkpoint_steps(member.run_dir)
    if expected == 0 or (steps and steps[-1] >= expected):
        return
    held = f"holds checkpoint {steps[-1]} at the newest" if steps else \
        "holds no complete checkpoint"
    raise ckpt.CheckpointError(
        f"--resume: {str(member.run_dir / METRICS_FILE)!r} records {rows} chunks but "
        f"{str(member.run_dir / ckpt.CHECKPOINT_DIR)!r} {held}; expected checkpoint "
        f"{expected} (or a later one). Nothing was changed: restore the checkpoints, or "
        f"train afresh in another --run-dir")


def _resume_metas(members: list[Member], logs: list[MetricsLog]) -> tuple[int | None, list[dict]]:
    """The chunk a resume continues from (None: from the start) and every member's
    checkpoint meta, checked before anything is written: the checkpoints cover what
    metrics.csv records, and each meta is complete and of the members' config."""
    chunk = resume_chunk(members)
    rows = [len(log.rows()) for log in logs]
    for member, count in zip(members, rows, strict=True):
        _check_checkpoints_cover(member, count)
    if chunk is None:
        return None, [FRESH_META] * len(members)
    metas = []
    for member, count in zip(members, rows, strict=True):
        path = ckpt.checkpoint_path(member.run_dir, chunk)
        meta = ckpt.check_compatible(path, member.config, ckpt.TRAINING_META)
        if count < meta["chunks"]:
            raise RunDirError(
                f"--resume: {str(member.run_dir / METRICS_FILE)!r} records {count} chunks "
                f"but checkpoint {str(path)!r} covers {meta['chunks']}; the metrics file "
                f"does not belong to this checkpoint. Nothing was changed: restore "
                f"{METRICS_FILE}, or train afresh in another --run-dir")
        metas.append(meta)
    return chunk, metas


def _truncate_logs(logs: Sequence[MetricsLog], chunks: int) -> None:
    """Cut every member's metrics.csv to the `chunks` rows its checkpoint covers."""
    for log in logs:
        try:
            log.truncate(chunks)
        except OSError as error:
            raise RunWriteError(f"cannot cut {str(log.path)!r} back to the {chunks} chunks "
                                f"of its checkpoint: {error.strerror or error} (the file is "
                                f"as it was; free disk space and run again with "
                                f"--resume)") from None


def _start_member(trainer: Trainer, member: Member, chunk: int | None,
                  values: Hyperparameters) -> TrainState:
    """One member's state: fresh (from its own `values` of the traced fields), or
    restored from its checkpoint of `chunk`."""
    state = initial_state(trainer, member.config.train.seed, values)
    if chunk is None:
        return state
    return ckpt.restore_state(ckpt.checkpoint_path(member.run_dir, chunk), state)


def compile_greedy_eval(trainer: Trainer, batched: bool = False):
    """`success_rate(actor_params, key)` over the config's greedy episodes, jitted
    once per `program_config` (the parameters and the key are arguments).

    Every member uses fixed greedy episodes of its own seed (`greedy_eval_key`);
    `batched` vmaps over members.
    """
    return _compiled_greedy_eval(program_config(trainer.config), batched)


@functools.lru_cache(maxsize=PROGRAM_CACHE_SIZE)
def _compiled_greedy_eval(config: Config, batched: bool):
    trainer = make_trainer(config)
    num_episodes = config.train.greedy_eval_episodes

    def success_rate(actor_params, key):
        TRACE_COUNTS["greedy_eval"] += 1
        outcomes = trainer.greedy_outcomes(actor_params, key, num_episodes)
        return jax.numpy.mean(outcomes == ENEMY_DESTROYED)

    return jax.jit(jax.vmap(success_rate) if batched else success_rate)


def greedy_eval_key(seed: int) -> jax.Array:
    """Key of a run's fixed greedy evaluation episodes (disjoint from training)."""
    return jax.random.fold_in(jax.random.key(seed), GREEDY_EVAL_STREAM)


def chunk_runner(config: Config, swept: tuple[str, ...], batched: bool):
    """`run(values, state, num_iterations) -> (state, metrics)`, jitted, state donated;
    one jitted function per (`program_config`, `swept`, `batched`), so that every
    run, resume and seed of a computation traces each chunk length once.

    `values` is the `Hyperparameters` of the `swept` fields (traced;
    `Hyperparameters()` when only seeds differ), from which each member's trainer
    is built inside the program (ValueError at trace time for other fields).
    With `batched` the state and values carry a leading member axis; the run
    continues from the members' shared `state.iteration`. With
    `train.num_devices` > 1 the state is in the device layout, sharded.
    """
    return _compiled_chunk(program_config(config), tuple(swept), batched)


@functools.lru_cache(maxsize=PROGRAM_CACHE_SIZE)
def _compiled_chunk(config: Config, swept: tuple[str, ...], batched: bool):
    def build_trainer(values: Hyperparameters) -> Trainer:
        return make_trainer(with_values(config, values))

    run = iterations_program(build_trainer, config.train.num_devices, batched)

    def counted_run(values: Hyperparameters, state, num_iterations):
        TRACE_COUNTS["chunk"] += 1
        if set(values.names) != set(swept):
            raise ValueError(f"this chunk program traces the fields {swept}, got values "
                             f"of {values.names}")
        return run(values, state, num_iterations)

    return jax.jit(counted_run, static_argnums=2, donate_argnums=1)


def _member_tree(tree: Any, index: int, batched: bool) -> Any:
    """Member `index`'s part of a (possibly seed-stacked) pytree."""
    return _unstack(tree, index) if batched else tree


def is_writer() -> bool:
    """Whether this process writes the run's files: the only one, or the first of a
    `jax.distributed` run (every process takes part in the checkpoints, orbax
    coordinating them)."""
    return jax.process_index() == 0


def _barrier(name: str) -> None:
    """Wait for every process of a `jax.distributed` run (nothing to wait for alone)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def member_sharding(num_devices: int) -> NamedSharding:
    """Members (the leading axis of every leaf) spread evenly over the first
    `num_devices` devices."""
    return NamedSharding(device_mesh(num_devices), PartitionSpec(DATA_AXIS))


def _checked_members(members: Sequence[Member], batched: bool) -> list[Member]:
    """`members` as a list; ValueError unless they can train in one program (one member
    without `batched`, and a single `static_key`)."""
    members = list(members)
    if not members or (not batched and len(members) != 1):
        raise ValueError(f"run_members needs one member, or several with batched; got "
                         f"{len(members)} (batched={batched})")
    if len({static_key(member.config) for member in members}) != 1:
        raise ValueError("the members differ in fields that shape the program; train them "
                         "in separate groups (uavdef_jax.training.traced.static_key)")
    return members


def _traced_values(members: Sequence[Member], batched: bool,
                   traced: Sequence[str] | None = None
                   ) -> tuple[tuple[str, ...], Hyperparameters]:
    """The traced fields (`traced`, default those in which the members differ) and the
    members' values of them: [num_members] each with `batched`, the single member's
    scalars without."""
    configs = [member.config for member in members]
    swept = swept_fields(configs) if traced is None else tuple(traced)
    values = stacked_values(configs, swept)
    return swept, (values if batched else _unstack(values, 0))


def _prepare_run_dirs(members: Sequence[Member], resume: bool) -> None:
    """Check that every member's run dir can take its run (`prepare_run_dir`)."""
    for member in members:
        prepare_run_dir(member.run_dir, member.config, resume)


def check_devices(config: Config) -> None:
    """Raise `DeviceError` (before anything is written) if JAX sees fewer devices than
    `train.num_devices`."""
    if config.train.num_devices > 1:
        device_mesh(config.train.num_devices)


def _check_disk_space(trainer: Trainer, members: Sequence[Member], progress: bool) -> None:
    """Refuse (`RunDirError`, nothing written) a disk that cannot hold the members'
    checkpoints at their peak; with `progress` the writer says what they take."""
    plan = disk_plan(members, [checkpoint_bytes(trainer)] * len(members))
    check_disk(plan)
    if progress and is_writer():
        print(plan.describe(), file=sys.stderr)


def _write_configs(members: Sequence[Member]) -> None:
    """On the writer process, check that every run dir can be written and write its
    config.yaml (again on a resume: the storage fields may have changed)."""
    if not is_writer():
        return
    for member in members:
        check_writable(member.run_dir)
        _write_config(member)


def _episodes_so_far(logs: Sequence[MetricsLog]) -> list[int]:
    """Episodes each member has finished in the rows of its metrics.csv."""
    return [sum(int(float(row["episodes_in_chunk"])) for row in log.rows()) for log in logs]


def _greedy_evaluator(trainer: Trainer, members: Sequence[Member], batched: bool
                      ) -> Callable[[TrainState], np.ndarray]:
    """`rates(state)`: the greedy success rate of every member's policy [num_members],
    over the member's fixed greedy episodes (NaN when the config runs none)."""
    keys = [greedy_eval_key(member.greedy_seed) for member in members]
    key = _stack(keys) if batched else keys[0]
    if not trainer.config.train.greedy_eval_episodes:
        return lambda state: np.full(len(members), np.nan)
    success_rate = compile_greedy_eval(trainer, batched)
    policy_params = (jax.vmap(trainer.agent.policy_params) if batched else
                     trainer.agent.policy_params)

    def rates(state: TrainState) -> np.ndarray:
        return np.atleast_1d(np.asarray(success_rate(policy_params(state.agent), key)))

    return rates


def _run_chunk(run_chunk, values: Hyperparameters, state: TrainState, num_iterations: int
               ) -> tuple[TrainState, Any]:
    """`num_iterations` iterations of the compiled chunk: the new state and the chunk's
    `IterationMetrics` on the host (fetching them waits for the chunk to finish)."""
    state, metrics = run_chunk(values, state, num_iterations)
    return state, jax.device_get(metrics)


def _greedy_due(config: Config, chunk: int) -> bool:
    """Whether the greedy evaluation runs after `chunk`."""
    return chunk % config.train.greedy_eval_every_chunks == 0


def _checkpoint_due(config: Config, chunk: int, num_chunks: int) -> bool:
    """Whether a checkpoint is written after `chunk`: every `checkpoint_every_chunks`
    chunks, and after the last."""
    return chunk == num_chunks or chunk % config.train.checkpoint_every_chunks == 0


def _keep_best_policies(trainer: Trainer, members: Sequence[Member], state: TrainState,
                        batched: bool, chunk: int, greedy: np.ndarray, best: Sequence[float]
                        ) -> list[float]:
    """Save the policy of every member whose greedy success beats its best so far (never
    a NaN) as its best policy of `chunk`; the members' new bests."""
    best = list(best)
    for index, member in enumerate(members):
        if greedy[index] > best[index]:  # False for NaN
            best[index] = float(greedy[index])
            agent = _member_tree(state.agent, index, batched)
            ckpt.save_best_policy(member.run_dir, chunk, trainer.agent.policy_params(agent),
                                  {"chunks": chunk, "greedy_success_rate": best[index]})
    return best


@dataclasses.dataclass(frozen=True)
class _ChunkClock:
    """Where the run stands after a chunk, the same for every member."""

    chunk: int  # the chunk just run, from 1
    iterations: int  # done by the end of it
    chunk_iterations: int  # run in it
    wall_time_s: float  # of the whole run so far (greedy evaluations included)
    elapsed_s: float  # of the chunk's program alone


def _metrics_row(config: Config, clock: _ChunkClock, agent: Any, metrics: Any,
                 greedy: float, episodes_before: int) -> dict[str, Any]:
    """One member's metrics.csv row of a chunk: progress counters, speeds, its greedy
    success, then its learning metrics (`chunk_row`) and `parameter_stats`."""
    per_iteration = config.train.num_envs * config.train.steps_per_iteration
    learning = chunk_row(metrics)
    return {
        "chunk": clock.chunk,
        "iteration": clock.iterations,
        "env_steps": clock.iterations * per_iteration,
        "agent_steps": clock.iterations * per_iteration * config.env.num_uavs,
        "updates": int(agent.update_count),
        "episodes": episodes_before + learning["episodes_in_chunk"],
        "wall_time_s": clock.wall_time_s,
        "env_steps_per_s": clock.chunk_iterations * per_iteration / clock.elapsed_s,
        "updates_per_s": int(metrics.updates.sum()) / clock.elapsed_s,
        "greedy_success_rate": float(greedy),
        **learning,
        **parameter_stats(agent),
    }


def _metrics_rows(config: Config, clock: _ChunkClock, state: TrainState, metrics: Any,
                  batched: bool, greedy: np.ndarray, episodes: Sequence[int]
                  ) -> list[dict[str, Any]]:
    """Every member's `_metrics_row` of the chunk, in the members' order."""
    return [_metrics_row(config, clock, _member_tree(state.agent, index, batched),
                         _member_tree(metrics, index, batched), greedy[index], before)
            for index, before in enumerate(episodes)]


def _tensorboard_writers(members: Sequence[Member]) -> list[Any] | None:
    """A tensorboardX `SummaryWriter` into each member's `tensorboard/` dir; None when
    tensorboardX is not installed."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return [SummaryWriter(str(member.run_dir / "tensorboard")) for member in members]


@contextlib.contextmanager
def _run_progress(members: Sequence[Member], logs: Sequence[MetricsLog], config: Config,
                  iterations_done: int, progress: bool, progress_fn: ProgressFn | None
                  ) -> Iterator[ProgressFn]:
    """The run's one progress callback, its writers closed on exit.

    On the writer process it appends the rows to the members' metrics.csv, to
    TensorBoard when tensorboardX is installed and (with `progress`) to a tqdm bar
    of env steps started at `iterations_done`, then calls `progress_fn`; on the
    other processes of a `jax.distributed` run it does nothing.
    """
    if not is_writer():
        yield no_progress
        return
    with contextlib.ExitStack() as stack:
        callbacks = [metrics_csv_progress(logs)]
        boards = _tensorboard_writers(members)
        if boards is not None:
            for board in boards:
                stack.callback(board.close)
            callbacks.append(tensorboard_progress(boards))
        if progress:
            per_iteration = config.train.num_envs * config.train.steps_per_iteration
            bar = stack.enter_context(tqdm(
                total=config.num_iterations * per_iteration,
                initial=iterations_done * per_iteration, unit="env-step", unit_scale=True,
                dynamic_ncols=True))
            callbacks.append(progress_bar_progress(bar))
        if progress_fn is not None:
            callbacks.append(progress_fn)
        yield compose_progress(*callbacks)


@contextlib.contextmanager
def _write_errors_stop_the_run(members: Sequence[Member]) -> Iterator[None]:
    """Turn a write that fails while training (a full disk) into `RunWriteError`,
    saying what is intact and how to continue."""
    try:
        yield
    except ckpt.CheckpointError as error:
        raise RunWriteError(f"{error}; the run stopped: free disk space (or fix the dir's "
                            f"permissions) and run again with --resume") from error
    except OSError as error:
        raise RunWriteError(f"cannot write {error.filename or 'a file of the run'!r}: "
                            f"{error.strerror or error}; the run stopped and "
                            f"{_stopped_hint(members)}") from error


def _sync_run_files(members: Sequence[Member], logs: Sequence[MetricsLog]) -> None:
    """fsync every member's metrics.csv, config.yaml and run dir (their entries): what
    the checkpoint about to be written refers to survives a power loss."""
    for member, log in zip(members, logs, strict=True):
        log.sync()
        fsync_file(member.run_dir / CONFIG_FILE)
        fsync_file(member.run_dir)


def _save_checkpoints(trainer: Trainer, members: list[Member], state: TrainState,
                      batched: bool, chunk: int, wall_time: float, best: list[float]) -> None:
    """Checkpoint `chunk` of every member, then prune each to its `keep_checkpoints`: a
    kill between two members' saves leaves a chunk that every member still holds."""
    for index, member in enumerate(members):
        member_state = _member_tree(state, index, batched)
        ckpt.save_checkpoint(member.run_dir, chunk, member_state,
                             trainer.agent.policy_params(member_state.agent), {
                                 "chunks": chunk, "wall_time_s": wall_time,
                                 "best_greedy_success": best[index],
                                 "config": config_to_dict(member.config),
                             }, keep=None)
    for member in members:
        ckpt.prune_checkpoints(member.run_dir, member.config.train.keep_checkpoints)


BetweenChunks = Callable[[int, TrainState, Hyperparameters, list[Member], np.ndarray],
                         tuple[TrainState, Hyperparameters, list[Member]]]


def _between_chunks(hook: BetweenChunks, chunk: int, state: TrainState,
                    values: Hyperparameters, members: list[Member], greedy: np.ndarray
                    ) -> tuple[TrainState, Hyperparameters, list[Member]]:
    """`hook`'s new state, values and members; writes the config.yaml of every member
    whose config it changed (on the writer process)."""
    state, values, changed = hook(chunk, state, values, list(members), greedy)
    _write_configs([new for old, new in zip(members, changed, strict=True)
                    if new.config != old.config])
    return state, values, changed


def run_training(config: Config, run_dir: str | Path, resume: bool = False,
                 progress: bool = True, seeds: Sequence[int] | None = None,
                 progress_fn: ProgressFn | None = None) -> RunResult:
    """Train `config` into `run_dir` (or continue it with `resume=True`).

    With `seeds`, every seed trains at once in one vmapped program and writes a
    complete single-seed run (config, metrics, checkpoints, best policy) to
    `<run_dir>/seed_<seed>`; `RunResult.state` then carries a leading seed axis.
    `progress_fn(chunk, rows)` is called after each chunk (see `run_members`).
    """
    run_dir = Path(run_dir)
    members = _members(config, run_dir, seeds)
    check_devices(config)
    with lock_run_dir(run_dir) if is_writer() else contextlib.nullcontext():
        return run_members(members, resume, progress, batched=seeds is not None,
                           run_dir=run_dir, progress_fn=progress_fn)


def run_members(members: Sequence[Member], resume: bool = False, progress: bool = True,
                batched: bool = True, run_dir: str | Path | None = None,
                progress_fn: ProgressFn | None = None, traced: Sequence[str] | None = None,
                between_chunks: BetweenChunks | None = None, member_devices: int = 1
                ) -> RunResult:
    """Train `members` at once in one vmapped program, each into its own run dir.

    The members' configs may differ in their seeds and in `TRACEABLE_FIELDS`
    only (one `static_key`): the differing values are traced, one per member
    (`traced` names the traced fields instead: they may then change between
    chunks). `batched=False` runs a single member without the member axis.

    `between_chunks(chunk, state, values, members, greedy)`, called after each
    chunk's rows and before its checkpoint, may return a changed state, values of
    the traced fields and members (population-based training's exploit step); the
    config.yaml of a member whose config changed is written again, and the chunk's
    checkpoint holds the new state and configs.

    After each chunk the rows (one per member, the columns of metrics.csv) go to
    the members' metrics.csv, to TensorBoard when tensorboardX is installed, to
    the progress bar with `progress`, and then to `progress_fn(chunk, rows)`
    (`uavdef_jax.training.progress`), on the writer process only (`is_writer`).
    The caller has checked the devices (`check_devices`) and holds the run dir's lock
    (`lock_run_dir`), as `run_training` and `train_sweep` do.

    `member_devices` M > 1 spreads the members over the first M devices (M divides
    their number; each member's state whole on one device, `member_sharding`), and
    the compiled programs are partitioned along the member axis; it does not combine
    with `train.num_devices` > 1, which splits every member's env slots instead.
    """
    members = _checked_members(members, batched)
    if member_devices > 1 and (len(members) % member_devices
                               or members[0].config.train.num_devices > 1):
        raise ValueError(f"member_devices={member_devices} needs a number of members it "
                         f"divides ({len(members)}) and train.num_devices=1")
    config = members[0].config
    swept, values = _traced_values(members, batched, traced)
    _prepare_run_dirs(members, resume)
    logs = [MetricsLog(member.run_dir / METRICS_FILE) for member in members]
    chunk, metas = _resume_metas(members, logs) if resume else (None, [FRESH_META] * len(members))
    trainer = make_trainer(config)
    _check_disk_space(trainer, members, progress)
    _barrier("run dirs checked")
    _write_configs(members)
    chunks_done, wall_time = int(metas[0]["chunks"]), float(metas[0]["wall_time_s"])
    best = [float(meta["best_greedy_success"]) for meta in metas]
    if resume and is_writer():
        _truncate_logs(logs, chunks_done)
    states = [_start_member(trainer, member, chunk,
                            _unstack(values, index) if batched else values)
              for index, member in enumerate(members)]
    _barrier("run started")
    state = _stack_members(trainer, states) if batched else states[0]
    if member_devices > 1:
        state = jax.device_put(state, member_sharding(member_devices))
    run_chunk = chunk_runner(config, swept, batched)
    greedy_rates = _greedy_evaluator(trainer, members, batched)
    sizes = chunk_sizes(config)
    episodes = _episodes_so_far(logs)
    rows: list[dict[str, Any]] = []
    with _write_errors_stop_the_run(members), _run_progress(
            members, logs, config, sum(sizes[:chunks_done]), progress, progress_fn) as report:
        for chunk in range(chunks_done + 1, len(sizes) + 1):
            started = time.perf_counter()
            state, metrics = _run_chunk(run_chunk, values, state, sizes[chunk - 1])
            elapsed = time.perf_counter() - started
            greedy = (greedy_rates(state) if _greedy_due(config, chunk) else
                      np.full(len(members), np.nan))
            wall_time += time.perf_counter() - started
            best = _keep_best_policies(trainer, members, state, batched, chunk, greedy, best)
            clock = _ChunkClock(chunk, sum(sizes[:chunk]), sizes[chunk - 1], wall_time, elapsed)
            rows = _metrics_rows(config, clock, state, metrics, batched, greedy, episodes)
            episodes = [row["episodes"] for row in rows]
            report(chunk, rows)
            if between_chunks is not None:
                started = time.perf_counter()
                state, values, members = _between_chunks(between_chunks, chunk, state,
                                                         values, members, greedy)
                wall_time += time.perf_counter() - started
            if _checkpoint_due(config, chunk, len(sizes)):
                if is_writer():
                    _sync_run_files(members, logs)
                _save_checkpoints(trainer, members, state, batched, chunk, wall_time, best)
    return RunResult(run_dir=Path(run_dir) if run_dir is not None else members[0].run_dir,
                     state=state, last_row=rows[0] if rows else {}, chunks=len(sizes),
                     seed_rows=rows)
