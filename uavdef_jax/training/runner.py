"""The chunked runner behind `train.py`: the fused iteration, run in jitted chunks.

Each chunk is one call of the compiled `run_iterations` with the state donated;
between chunks the runner appends a row to `metrics.csv` (and to TensorBoard
when tensorboardX is installed), updates the progress bar and, every
`checkpoint_every_chunks` chunks and at the end, writes a checkpoint. A resumed
run continues from the latest checkpoint and reproduces the metrics the
uninterrupted run would have written.

Before anything is written the runner checks that the run dir can be written
and that its disk can hold the checkpoints at their peak (`disk_plan`). A write
that fails later (a full disk) stops the run with `RunWriteError`, leaving the
latest complete checkpoint as it was.
"""

from __future__ import annotations

import collections
import dataclasses
import functools
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from tqdm import tqdm

from uavdef_jax.config import Config, TrainConfig, config_to_dict, save_config
from uavdef_jax.devices import device_mesh
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.rundir import (
    CONFIG_FILE,
    METRICS_FILE,
    RunDirError,
    RunWriteError,
    check_writable,
    prepare_run_dir,
    seed_run_dir,
)
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.metrics import MetricsLog, chunk_row, parameter_stats
from uavdef_jax.training.program import Trainer, TrainState, iterations_program, make_trainer
from uavdef_jax.training.sharding import state_shardings
from uavdef_jax.training.traced import stacked_values, static_key, swept_fields, with_values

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
    return _checkpoint_bytes(program_config(trainer.config))


@functools.lru_cache(maxsize=PROGRAM_CACHE_SIZE)
def _checkpoint_bytes(config: Config) -> tuple[int, int]:
    trainer = make_trainer(config)

    def saved_arrays(key):
        state = trainer.init(key)
        return state.replace(key=jax.random.key_data(state.key)), \
            trainer.agent.policy_params(state.agent)

    state, policy = jax.eval_shape(saved_arrays, jax.random.key(0))
    policy_bytes = int(COMPRESSION_SLACK * ckpt.tree_nbytes(policy)) + METADATA_BYTES
    return int(COMPRESSION_SLACK * ckpt.tree_nbytes(state)) + policy_bytes, policy_bytes


def _existing_ancestor(path: Path) -> Path:
    path = path.absolute()
    while not path.exists():
        path = path.parent
    return path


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
                  f"{format_bytes(sizes[0][0])} (the whole replay buffer, uncompressed), "
                  f"plus best policies")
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
    """One member of a vmapped program: its config (seed and traced values) and run dir."""

    config: Config
    run_dir: Path


def _members(config: Config, run_dir: Path, seeds: Sequence[int] | None) -> list[Member]:
    if seeds is None:
        return [Member(config, run_dir)]
    if not seeds or len(set(seeds)) != len(seeds) or min(seeds) < 0:
        raise RunDirError(f"seeds={list(seeds)!r} is invalid: give distinct seeds >= 0")
    return [Member(dataclasses.replace(config, train=dataclasses.replace(config.train, seed=s)),
                   seed_run_dir(run_dir, s)) for s in seeds]


def _tensorboard_writer(run_dir: Path):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(run_dir / "tensorboard"))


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

    def init(key):
        TRACE_COUNTS["init"] += 1
        return trainer.init(key)

    if trainer.num_shards == 1:
        return jax.jit(init)
    shardings = state_shardings(jax.eval_shape(trainer.init, jax.random.key(0)),
                                device_mesh(trainer.num_shards), batched=False)
    return jax.jit(init, out_shardings=shardings)


def initial_state(trainer: Trainer, seed: int) -> TrainState:
    """`trainer.init` of `seed`, computed on (and sharded over) the run's devices
    (compiled once per `program_config`)."""
    return _compiled_init(program_config(trainer.config))(jax.random.key(seed))


def _stack_members(trainer: Trainer, states: Sequence[TrainState]) -> TrainState:
    """The members' states stacked on a leading member axis (kept sharded over devices)."""
    if trainer.num_shards == 1:
        return _stack(states)
    shardings = state_shardings(jax.eval_shape(_stack, states),
                                device_mesh(trainer.num_shards), batched=True)
    return jax.jit(_stack, out_shardings=shardings)(states)


def _resume_chunk(members: list[Member]) -> int | None:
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


def _start_member(trainer: Trainer, member: Member, chunk: int | None
                  ) -> tuple[TrainState, dict]:
    """(state, meta) of one member: fresh, or restored from its checkpoint of `chunk`."""
    state = initial_state(trainer, member.config.train.seed)
    if chunk is None:
        return state, {"chunks": 0, "wall_time_s": 0.0, "best_greedy_success": -1.0}
    path = ckpt.checkpoint_path(member.run_dir, chunk)
    meta = ckpt.check_compatible(path, member.config)
    return ckpt.restore_state(path, state), meta


def _start_states(trainer: Trainer, members: list[Member], resume: bool,
                  logs: list[MetricsLog]):
    """Per-member start states and (chunks done, wall time so far, best greedy successes)."""
    chunk = _resume_chunk(members) if resume else None
    started = [_start_member(trainer, member, chunk) for member in members]
    done = int(started[0][1]["chunks"])
    if resume and is_writer():
        for log in logs:
            log.truncate(done)
    return ([state for state, _ in started], done, float(started[0][1]["wall_time_s"]),
            [float(meta["best_greedy_success"]) for _, meta in started])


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

    `values` are the members' values of the `swept` fields (traced; () when only
    seeds differ), from which each member's trainer is built inside the program.
    With `batched` the state and values carry a leading member axis; the run
    continues from the members' shared `state.iteration`. With
    `train.num_devices` > 1 the state is in the device layout, sharded.
    """
    return _compiled_chunk(program_config(config), tuple(swept), batched)


@functools.lru_cache(maxsize=PROGRAM_CACHE_SIZE)
def _compiled_chunk(config: Config, swept: tuple[str, ...], batched: bool):
    def build_trainer(values):
        return make_trainer(with_values(config, swept, values))

    run = iterations_program(build_trainer, config.train.num_devices, batched)

    def counted_run(values, state, num_iterations):
        TRACE_COUNTS["chunk"] += 1
        return run(values, state, num_iterations)

    return jax.jit(counted_run, static_argnums=2, donate_argnums=1)


def _member_tree(tree: Any, index: int, batched: bool) -> Any:
    """Member `index`'s part of a (possibly seed-stacked) pytree."""
    return _unstack(tree, index) if batched else tree


def _greedy_rates(greedy_success, trainer: Trainer, state: TrainState, key: jax.Array,
                  batched: bool, num_members: int) -> np.ndarray:
    """Greedy success of every member's evaluated policy [num_members] (NaN: not due)."""
    if greedy_success is None:
        return np.full(num_members, np.nan)
    policy_params = jax.vmap(trainer.agent.policy_params) if batched else \
        trainer.agent.policy_params
    return np.atleast_1d(np.asarray(greedy_success(policy_params(state.agent), key)))


def is_writer() -> bool:
    """Whether this process writes the run's files: the only one, or the first of a
    `jax.distributed` run (every process takes part in the checkpoints, orbax
    coordinating them)."""
    return jax.process_index() == 0


def _barrier(name: str) -> None:
    """Wait for every process of a `jax.distributed` run (nothing to wait for alone)."""
    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def _log_row(log: MetricsLog, writer: Any, row: dict[str, Any]) -> None:
    if not is_writer():
        return
    log.append(row)
    if writer is not None:
        for name, value in row.items():
            writer.add_scalar(name, value, row["env_steps"])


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


def run_training(config: Config, run_dir: str | Path, resume: bool = False,
                 progress: bool = True, seeds: Sequence[int] | None = None) -> RunResult:
    """Train `config` into `run_dir` (or continue it with `resume=True`).

    With `seeds`, every seed trains at once in one vmapped program and writes a
    complete single-seed run (config, metrics, checkpoints, best policy) to
    `<run_dir>/seed_<seed>`; `RunResult.state` then carries a leading seed axis.
    """
    run_dir = Path(run_dir)
    return run_members(_members(config, run_dir, seeds), resume, progress,
                       batched=seeds is not None, run_dir=run_dir)


def run_members(members: Sequence[Member], resume: bool = False, progress: bool = True,
                batched: bool = True, run_dir: str | Path | None = None) -> RunResult:
    """Train `members` at once in one vmapped program, each into its own run dir.

    The members' configs may differ in their seeds and in `TRACEABLE_FIELDS`
    only (one `static_key`): the differing values are traced, one per member.
    `batched=False` runs a single member without the member axis.
    """
    members = list(members)
    if not members or (not batched and len(members) != 1):
        raise ValueError(f"run_members needs one member, or several with batched; got "
                         f"{len(members)} (batched={batched})")
    if len({static_key(member.config) for member in members}) != 1:
        raise ValueError("the members differ in fields that shape the program; train them "
                         "in separate groups (uavdef_jax.training.traced.static_key)")
    config = members[0].config
    swept = swept_fields([member.config for member in members])
    values = stacked_values([member.config for member in members], swept)
    if not batched:
        values = tuple(v[0] for v in values)
    for member in members:
        prepare_run_dir(member.run_dir, member.config, resume)
    trainer = make_trainer(config)
    plan = disk_plan(members, [checkpoint_bytes(trainer)] * len(members))
    check_disk(plan)
    if progress and is_writer():
        print(plan.describe(), file=sys.stderr)
    _barrier("run dirs checked")
    if is_writer():
        for member in members:
            check_writable(member.run_dir)
            _write_config(member)  # on resume: the storage fields may have changed
    logs = [MetricsLog(member.run_dir / METRICS_FILE) for member in members]
    states, chunks_done, wall_time, best = _start_states(trainer, members, resume, logs)
    _barrier("run started")
    state = _stack_members(trainer, states) if batched else states[0]
    run_chunk = chunk_runner(config, swept, batched)
    keys = [greedy_eval_key(member.config.train.seed) for member in members]
    greedy_key = _stack(keys) if batched else keys[0]
    greedy_success = (compile_greedy_eval(trainer, batched)
                      if config.train.greedy_eval_episodes else None)
    sizes = chunk_sizes(config)
    per_iteration = config.train.num_envs * config.train.steps_per_iteration
    iterations = sum(sizes[:chunks_done])
    episodes = [sum(int(float(r["episodes_in_chunk"])) for r in log.rows()) for log in logs]
    writers = [_tensorboard_writer(member.run_dir) if is_writer() else None
               for member in members]
    bar = tqdm(total=config.num_iterations * per_iteration, initial=iterations * per_iteration,
               unit="env-step", unit_scale=True, disable=not progress or not is_writer(),
               dynamic_ncols=True)
    rows: list[dict[str, Any]] = []
    try:
        for chunk in range(chunks_done + 1, len(sizes) + 1):
            started = time.perf_counter()
            state, metrics = run_chunk(values, state, sizes[chunk - 1])
            metrics = jax.device_get(metrics)  # blocks until the chunk is done
            elapsed = time.perf_counter() - started
            due = chunk % config.train.greedy_eval_every_chunks == 0
            greedy = (_greedy_rates(greedy_success, trainer, state, greedy_key, batched,
                                    len(members)) if due else np.full(len(members), np.nan))
            wall_time += time.perf_counter() - started
            iterations += sizes[chunk - 1]
            rows = []
            for index, member in enumerate(members):
                agent = _member_tree(state.agent, index, batched)
                chunk_metrics = _member_tree(metrics, index, batched)
                if greedy[index] > best[index]:  # False for NaN
                    best[index] = float(greedy[index])
                    ckpt.save_best_policy(member.run_dir, chunk,
                                          trainer.agent.policy_params(agent),
                                          {"chunks": chunk, "greedy_success_rate": best[index]})
                learning = chunk_row(chunk_metrics)
                episodes[index] += learning["episodes_in_chunk"]
                rows.append({
                    "chunk": chunk,
                    "iteration": iterations,
                    "env_steps": iterations * per_iteration,
                    "agent_steps": iterations * per_iteration * config.env.num_uavs,
                    "updates": int(agent.update_count),
                    "episodes": episodes[index],
                    "wall_time_s": wall_time,
                    "env_steps_per_s": sizes[chunk - 1] * per_iteration / elapsed,
                    "updates_per_s": int(chunk_metrics.updates.sum()) / elapsed,
                    "greedy_success_rate": float(greedy[index]),
                    **learning,
                    **parameter_stats(agent),
                })
                _log_row(logs[index], writers[index], rows[-1])
            bar.update(sizes[chunk - 1] * per_iteration)
            bar.set_postfix(episodes=sum(episodes),
                            success=f"{np.mean([r['success_rate'] for r in rows]):.3f}",
                            greedy=f"{np.mean(greedy):.3f}",
                            ret=f"{np.mean([r['return_mean'] for r in rows]):.1f}",
                            refresh=False)
            if chunk == len(sizes) or chunk % config.train.checkpoint_every_chunks == 0:
                _save_checkpoints(trainer, members, state, batched, chunk, wall_time, best)
    except ckpt.CheckpointError as error:
        raise RunWriteError(f"{error}; the run stopped: free disk space (or fix the dir's "
                            f"permissions) and run again with --resume") from error
    except OSError as error:
        raise RunWriteError(f"cannot write {error.filename or 'a file of the run'!r}: "
                            f"{error.strerror or error}; the run stopped and "
                            f"{_stopped_hint(members)}") from error
    finally:
        bar.close()
        for writer in writers:
            if writer is not None:
                writer.close()
    return RunResult(run_dir=Path(run_dir) if run_dir is not None else members[0].run_dir,
                     state=state, last_row=rows[0] if rows else {}, chunks=len(sizes),
                     seed_rows=rows)
