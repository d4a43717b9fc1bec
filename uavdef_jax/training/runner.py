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
from pathlib import Path
from typing import Any

import jax
from tqdm import tqdm

from uavdef_jax.config import Config, config_to_dict, load_config, save_config
from uavdef_jax.env.reward import ENEMY_DESTROYED
from uavdef_jax.training import checkpoint as ckpt
from uavdef_jax.training.metrics import MetricsLog, chunk_row, parameter_stats
from uavdef_jax.training.program import Trainer, TrainState, make_trainer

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
    last_row: dict[str, float]
    chunks: int


def chunk_sizes(config: Config) -> list[int]:
    """Iterations of each chunk: full chunks, then the remainder (if any)."""
    full, rest = divmod(config.num_iterations, config.train.iterations_per_chunk)
    return [config.train.iterations_per_chunk] * full + ([rest] if rest else [])


def compile_chunk(trainer: Trainer):
    """`run(state, num_iterations) -> (state, metrics)`, jitted with the state donated."""
    return jax.jit(trainer.run_iterations, static_argnums=1, donate_argnums=0)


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
    run_dir.mkdir(parents=True, exist_ok=True)
    save_config(config, config_path)


def _tensorboard_writer(run_dir: Path):
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(run_dir / "tensorboard"))


def _start_state(trainer: Trainer, run_dir: Path, resume: bool, log: MetricsLog):
    """(state, chunks done, wall time so far, best greedy success): fresh or from a checkpoint."""
    state = jax.jit(trainer.init)(jax.random.key(trainer.config.train.seed))
    if not resume:
        return state, 0, 0.0, -1.0
    path = ckpt.latest_checkpoint(run_dir)
    if path is None:
        raise ckpt.CheckpointError(f"--resume: {str(run_dir)!r} holds no complete checkpoint "
                                   f"yet; start the run again without --resume in a new dir")
    meta = ckpt.check_compatible(path, trainer.config)
    state = ckpt.restore_state(path, state)
    log.truncate(meta["chunks"])
    return (state, int(meta["chunks"]), float(meta["wall_time_s"]),
            float(meta["best_greedy_success"]))


def compile_greedy_eval(trainer: Trainer):
    """`success_rate(actor_params)` over the config's greedy episodes (fixed seeds)."""
    config = trainer.config.train
    key = jax.random.fold_in(jax.random.key(config.seed), GREEDY_EVAL_STREAM)

    @jax.jit
    def success_rate(actor_params):
        outcomes = trainer.greedy_outcomes(actor_params, key, config.greedy_eval_episodes)
        return jax.numpy.mean(outcomes == ENEMY_DESTROYED)

    return success_rate


def _greedy_evaluation(success_rate, config: Config, run_dir: Path, chunk: int,
                       actor_params: Any, best: float) -> tuple[float, float]:
    """(greedy success after chunk `chunk`, or NaN when not due; best so far).

    A new best is saved to `<run_dir>/best_policy`.
    """
    if success_rate is None or chunk % config.train.greedy_eval_every_chunks:
        return float("nan"), best
    greedy = float(success_rate(actor_params))
    if greedy > best:
        best = greedy
        ckpt.save_best_policy(run_dir, chunk, actor_params,
                              {"chunks": chunk, "greedy_success_rate": greedy})
    return greedy, best


def run_training(config: Config, run_dir: str | Path, resume: bool = False,
                 progress: bool = True) -> RunResult:
    """Train `config` into `run_dir` (or continue it with `resume=True`)."""
    run_dir = Path(run_dir)
    _prepare_run_dir(run_dir, config, resume)
    trainer = make_trainer(config)
    log = MetricsLog(run_dir / METRICS_FILE)
    state, chunks_done, wall_time, best = _start_state(trainer, run_dir, resume, log)
    run_chunk = compile_chunk(trainer)
    greedy_success = compile_greedy_eval(trainer) if config.train.greedy_eval_episodes else None
    sizes = chunk_sizes(config)
    per_iteration = config.train.num_envs * config.train.steps_per_iteration
    iterations = sum(sizes[:chunks_done])
    episodes = sum(int(float(r["episodes_in_chunk"])) for r in log.rows())
    writer = _tensorboard_writer(run_dir)
    bar = tqdm(total=config.num_iterations * per_iteration, initial=iterations * per_iteration,
               unit="env-step", unit_scale=True, disable=not progress, dynamic_ncols=True)
    row: dict[str, Any] = {}
    try:
        for chunk in range(chunks_done + 1, len(sizes) + 1):
            started = time.perf_counter()
            state, metrics = run_chunk(state, sizes[chunk - 1])
            learning = chunk_row(metrics)  # blocks until the chunk is done
            elapsed = time.perf_counter() - started
            greedy, best = _greedy_evaluation(greedy_success, config, run_dir, chunk,
                                              state.agent.actor_params, best)
            wall_time += time.perf_counter() - started
            iterations += sizes[chunk - 1]
            episodes += learning["episodes_in_chunk"]
            row = {
                "chunk": chunk,
                "iteration": iterations,
                "env_steps": iterations * per_iteration,
                "agent_steps": iterations * per_iteration * config.env.num_uavs,
                "updates": int(state.agent.update_count),
                "episodes": episodes,
                "wall_time_s": wall_time,
                "env_steps_per_s": sizes[chunk - 1] * per_iteration / elapsed,
                "updates_per_s": int(metrics.updates.sum()) / elapsed,
                "greedy_success_rate": greedy,
                **learning,
                **parameter_stats(state.agent),
            }
            log.append(row)
            if writer is not None:
                for name, value in row.items():
                    writer.add_scalar(name, value, row["env_steps"])
            bar.update(sizes[chunk - 1] * per_iteration)
            bar.set_postfix(episodes=episodes, success=f"{row['success_rate']:.3f}",
                            greedy=f"{greedy:.3f}", ret=f"{row['return_mean']:.1f}",
                            refresh=False)
            if chunk == len(sizes) or chunk % config.train.checkpoint_every_chunks == 0:
                ckpt.save_checkpoint(run_dir, chunk, state, {
                    "chunks": chunk, "wall_time_s": wall_time, "best_greedy_success": best,
                    "config": config_to_dict(config),
                })
    finally:
        bar.close()
        if writer is not None:
            writer.close()
    return RunResult(run_dir=run_dir, state=state, last_row=row, chunks=len(sizes))
