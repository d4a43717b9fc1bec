"""The chunked runner behind `train.py`: the fused iteration, run in jitted chunks.

Each chunk is one call of the compiled `run_iterations` with the state donated;
between chunks the runner appends a row to `metrics.csv` (and to TensorBoard
when tensorboardX is installed), updates the progress bar and, every
`checkpoint_every_chunks` chunks and at the end, writes a checkpoint. A resumed
run continues from the latest checkpoint and reproduces the metrics the
uninterrupted run would have written.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.experimental import multihost_utils
from tqdm import tqdm

from uavdef_jax.config import Config, config_to_dict, load_config, save_config
from uavdef_jax.devices import device_mesh
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.metrics import MetricsLog, chunk_row, parameter_stats
from uavdef_jax.training.program import Trainer, TrainState, iterations_program, make_trainer
from uavdef_jax.training.sharding import state_shardings
from uavdef_jax.training.traced import stacked_values, static_key, swept_fields, with_values

CONFIG_FILE = "config.yaml"
METRICS_FILE = "metrics.csv"
GREEDY_EVAL_STREAM = 0x5EED  # folded into the run's seed: greedy episodes differ from training


class RunDirError(RuntimeError):
    """The run dir cannot be used as asked (would overwrite a run, or nothing to resume)."""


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


def _prepare_run_dir(run_dir: Path, config: Config, resume: bool) -> None:
    config_path = run_dir / CONFIG_FILE
    if resume:
        if not config_path.exists():
            raise RunDirError(f"--resume: {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
        saved, wanted = config_to_dict(load_config(config_path)), config_to_dict(config)
        if saved != wanted:
            raise RunDirError(f"--resume: the config differs from the one saved in "
                              f"{str(config_path)!r} ({ckpt.config_differences(saved, wanted)}); "
                              f"resume with the same config")
        return
    if config_path.exists() or (run_dir / METRICS_FILE).exists() or (
            run_dir / ckpt.CHECKPOINT_DIR).exists():
        raise RunDirError(f"{str(run_dir)!r} already holds a run; pass --resume to continue "
                          f"it or choose another --run-dir (nothing was overwritten)")


@dataclasses.dataclass(frozen=True)
class Member:
    """One member of a vmapped program: its config (seed and traced values) and run dir."""

    config: Config
    run_dir: Path


def seed_run_dir(run_dir: Path, seed: int) -> Path:
    """Where seed `seed` of a multi-seed run writes: `<run_dir>/seed_<seed>`."""
    return run_dir / f"seed_{seed}"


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


def initial_state(trainer: Trainer, seed: int) -> TrainState:
    """`trainer.init` of `seed`, computed on (and sharded over) the run's devices."""
    key = jax.random.key(seed)
    if trainer.num_shards == 1:
        return jax.jit(trainer.init)(key)
    shardings = state_shardings(jax.eval_shape(trainer.init, key),
                                device_mesh(trainer.num_shards), batched=False)
    return jax.jit(trainer.init, out_shardings=shardings)(key)


def _stack_members(trainer: Trainer, states: Sequence[TrainState]) -> TrainState:
    """The members' states stacked on a leading member axis (kept sharded over devices)."""
    if trainer.num_shards == 1:
        return _stack(states)
    shardings = state_shardings(jax.eval_shape(_stack, states),
                                device_mesh(trainer.num_shards), batched=True)
    return jax.jit(_stack, out_shardings=shardings)(states)


def _start_member(trainer: Trainer, member: Member, resume: bool) -> tuple[TrainState, dict]:
    """(state, meta) of one member: fresh, or restored from its latest checkpoint."""
    state = initial_state(trainer, member.config.train.seed)
    if not resume:
        return state, {"chunks": 0, "wall_time_s": 0.0, "best_greedy_success": -1.0}
    path = ckpt.latest_checkpoint(member.run_dir)
    if path is None:
        raise ckpt.CheckpointError(f"--resume: {str(member.run_dir)!r} holds no complete "
                                   f"checkpoint yet; start the run again without --resume in "
                                   f"a new dir")
    meta = ckpt.check_compatible(path, member.config)
    return ckpt.restore_state(path, state), meta


def _start_states(trainer: Trainer, members: list[Member], resume: bool,
                  logs: list[MetricsLog]):
    """Per-member start states and (chunks done, wall time so far, best greedy successes)."""
    started = [_start_member(trainer, member, resume) for member in members]
    chunks = {int(meta["chunks"]) for _, meta in started}
    if len(chunks) > 1:
        raise ckpt.CheckpointError(
            f"--resume: the seeds' latest checkpoints cover different chunks "
            f"({[str(m.run_dir) for m in members]} -> {[meta['chunks'] for _, meta in started]})"
            f"; resume each seed alone with train.py --run-dir")
    done = chunks.pop()
    if resume and is_writer():
        for log in logs:
            log.truncate(done)
    return ([state for state, _ in started], done, float(started[0][1]["wall_time_s"]),
            [float(meta["best_greedy_success"]) for _, meta in started])


def compile_greedy_eval(trainer: Trainer, batched: bool = False):
    """`success_rate(actor_params, key)` over the config's greedy episodes.

    Every member uses fixed greedy episodes of its own seed (`greedy_eval_key`);
    `batched` vmaps over members.
    """
    num_episodes = trainer.config.train.greedy_eval_episodes

    def success_rate(actor_params, key):
        outcomes = trainer.greedy_outcomes(actor_params, key, num_episodes)
        return jax.numpy.mean(outcomes == ENEMY_DESTROYED)

    return jax.jit(jax.vmap(success_rate) if batched else success_rate)


def greedy_eval_key(seed: int) -> jax.Array:
    """Key of a run's fixed greedy evaluation episodes (disjoint from training)."""
    return jax.random.fold_in(jax.random.key(seed), GREEDY_EVAL_STREAM)


def chunk_runner(config: Config, swept: tuple[str, ...], batched: bool):
    """`run(values, state, num_iterations, first_iteration) -> (state, metrics)`, jitted,
    state donated.

    `values` are the members' values of the `swept` fields (traced; () when only
    seeds differ), from which each member's trainer is built inside the program.
    With `batched` the state and values carry a leading member axis; the
    iteration index is shared by all members (unbatched). With
    `train.num_devices` > 1 the state is in the device layout, sharded.
    """
    def build_trainer(values):
        return make_trainer(with_values(config, swept, values))

    run = iterations_program(build_trainer, config.train.num_devices, batched)
    return jax.jit(run, static_argnums=2, donate_argnums=1)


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
    for index, member in enumerate(members):
        member_state = _member_tree(state, index, batched)
        ckpt.save_checkpoint(member.run_dir, chunk, member_state,
                             trainer.agent.policy_params(member_state.agent), {
                                 "chunks": chunk, "wall_time_s": wall_time,
                                 "best_greedy_success": best[index],
                                 "config": config_to_dict(member.config),
                             })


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
        _prepare_run_dir(member.run_dir, member.config, resume)
    _barrier("run dirs checked")
    if not resume and is_writer():
        for member in members:
            member.run_dir.mkdir(parents=True, exist_ok=True)
            save_config(member.config, member.run_dir / CONFIG_FILE)
    trainer = make_trainer(config)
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
            state, metrics = run_chunk(values, state, sizes[chunk - 1], np.int32(iterations))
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
    finally:
        bar.close()
        for writer in writers:
            if writer is not None:
                writer.close()
    return RunResult(run_dir=Path(run_dir) if run_dir is not None else members[0].run_dir,
                     state=state, last_row=rows[0] if rows else {}, chunks=len(sizes),
                     seed_rows=rows)
