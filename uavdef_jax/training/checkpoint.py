"""Checkpoints of a training run (orbax-checkpoint), in `<run_dir>/checkpoints/<chunk>`.

A checkpoint holds three items:
- ``state``: the whole `TrainState` (networks, optimiser states, replay
  buffer, env states, PRNG key, counters), enough to continue bit for bit;
- ``policy``: the actor parameters alone, for evaluation;
- ``meta``: JSON with the resolved config, the chunk count and wall time.

Orbax writes each checkpoint to a temporary directory and renames it when it
is complete, so a process killed mid-save leaves no half checkpoint behind.
Every failure to find or read one raises `CheckpointError` with the reason.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from uavdef_jax.config import Config, config_to_dict

CHECKPOINT_DIR = "checkpoints"
BEST_POLICY_DIR = "best_policy"
BEST = "best"  # `--checkpoint best`: the policy with the highest greedy success so far
MAX_TO_KEEP = 2


class CheckpointError(RuntimeError):
    """A checkpoint is missing, partial, unreadable or from another config."""


def _key_data(state: Any) -> Any:
    """`state` with its typed PRNG key as raw uint32 data (orbax stores plain arrays)."""
    return state.replace(key=jax.random.key_data(state.key))


def _wrap_key(state: Any) -> Any:
    return state.replace(key=jax.random.wrap_key_data(state.key))


def _manager(run_dir: Path, create: bool, subdir: str = CHECKPOINT_DIR,
             max_to_keep: int = MAX_TO_KEEP) -> ocp.CheckpointManager:
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create)
    return ocp.CheckpointManager((run_dir / subdir).absolute(), options=options)


def save_checkpoint(run_dir: Path, chunk: int, state: Any, policy_params: Any,
                    meta: dict[str, Any]) -> None:
    """Write checkpoint number `chunk` (blocks until it is complete on disk).

    `policy_params` are the actor parameters saved as the ``policy`` item (the
    online actor, or its moving average).
    """
    with _manager(run_dir, create=True) as manager:
        manager.save(chunk, args=ocp.args.Composite(
            state=ocp.args.StandardSave(_key_data(state)),
            policy=ocp.args.StandardSave(policy_params),
            meta=ocp.args.JsonSave(meta),
        ))
        manager.wait_until_finished()


def save_best_policy(run_dir: Path, chunk: int, actor_params: Any,
                     meta: dict[str, Any]) -> None:
    """Keep `actor_params` as the run's best policy (only the newest best is kept).

    A resumed run replays the chunks after its checkpoint; a best policy that
    the interrupted run already saved for `chunk` is replaced by the replayed one
    (the same parameters: resuming is exact).
    """
    with _manager(run_dir, create=True, subdir=BEST_POLICY_DIR, max_to_keep=1) as manager:
        if chunk in manager.all_steps():
            manager.delete(chunk)
        manager.save(chunk, args=ocp.args.Composite(
            policy=ocp.args.StandardSave(actor_params), meta=ocp.args.JsonSave(meta)),
            force=True)
        manager.wait_until_finished()


def latest_checkpoint(run_dir: Path, subdir: str = CHECKPOINT_DIR) -> Path | None:
    """Path of the newest complete checkpoint of a run, or None if there is none."""
    directory = run_dir / subdir
    if not directory.is_dir():
        return None
    with _manager(run_dir, create=False, subdir=subdir) as manager:
        step = manager.latest_step()
    return None if step is None else directory / str(step)


def resolve_checkpoint(run_dir: Path, checkpoint: str | Path | None) -> Path:
    """The checkpoint to load: `checkpoint` if given (``"best"``: the best policy so
    far), else the run's latest."""
    if str(checkpoint) == BEST:
        path = latest_checkpoint(run_dir, BEST_POLICY_DIR)
        if path is None:
            raise CheckpointError(f"run dir {str(run_dir)!r} holds no best policy (looked in "
                                  f"{str(run_dir / BEST_POLICY_DIR)!r}; train with "
                                  f"train.greedy_eval_episodes > 0)")
        return path
    if checkpoint is not None:
        path = Path(checkpoint)
        if not path.is_dir():
            raise CheckpointError(f"checkpoint {str(path)!r} does not exist")
        return path
    path = latest_checkpoint(run_dir)
    if path is None:
        raise CheckpointError(f"run dir {str(run_dir)!r} holds no complete checkpoint "
                              f"(looked in {str(run_dir / CHECKPOINT_DIR)!r})")
    return path


def _require_items(path: Path, names: tuple[str, ...]) -> None:
    missing = [name for name in names if not (path / name).is_dir()]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} is partial or not a checkpoint of "
                              f"this project: missing item(s) {missing}")


def read_meta(path: Path) -> dict[str, Any]:
    """The JSON metadata of a checkpoint."""
    _require_items(path, ("meta",))
    try:
        return ocp.Checkpointer(ocp.JsonCheckpointHandler()).restore(path.absolute() / "meta")
    except Exception as error:  # orbax raises many kinds; all mean the same to the user
        raise CheckpointError(f"cannot read the metadata of checkpoint {str(path)!r}: "
                              f"{error}") from None


def check_compatible(path: Path, config: Config) -> dict[str, Any]:
    """The checkpoint's metadata, after checking it was written with `config`."""
    meta = read_meta(path)
    saved = meta.get("config")
    expected = json.loads(json.dumps(config_to_dict(config)))
    if saved != expected:
        differences = config_differences(saved or {}, expected)
        raise CheckpointError(f"checkpoint {str(path)!r} comes from an incompatible config; "
                              f"differing keys: {differences}")
    return meta


def config_differences(saved: dict, expected: dict) -> list[str]:
    """``section.key: a (saved) vs b (given)`` for each key two config dicts disagree on."""
    keys = []
    for section in sorted(set(saved) | set(expected)):
        a, b = saved.get(section, {}), expected.get(section, {})
        if not isinstance(a, dict) or not isinstance(b, dict):
            keys.append(section)
            continue
        keys += [f"{section}.{k}: {a.get(k)!r} (saved) vs {b.get(k)!r} (given)"
                 for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return keys


def _restore(path: Path, item: str, abstract: Any) -> Any:
    _require_items(path, (item,))
    try:
        return ocp.StandardCheckpointer().restore(path.absolute() / item, abstract)
    except Exception as error:  # orbax raises many kinds; all mean the same to the user
        raise CheckpointError(f"cannot restore {item!r} from checkpoint {str(path)!r} "
                              f"(partial, corrupt or from another config): {error}") from None


def restore_state(path: Path, template: Any) -> Any:
    """The `TrainState` of a checkpoint, shaped like `template` (a fresh state)."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _key_data(template))
    restored = _restore(path, "state", abstract)
    _check_shapes(path, abstract, restored)
    return _wrap_key(restored)


def restore_policy(path: Path, template: Any) -> Any:
    """The actor parameters of a checkpoint, shaped like `template`."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    restored = _restore(path, "policy", abstract)
    _check_shapes(path, abstract, restored)
    return restored


def _check_shapes(path: Path, abstract: Any, restored: Any) -> None:
    for want, got in zip(jax.tree.leaves(abstract), jax.tree.leaves(restored), strict=True):
        if tuple(want.shape) != tuple(np.shape(got)):
            raise CheckpointError(f"checkpoint {str(path)!r} holds arrays of shape "
                                  f"{np.shape(got)} where this config needs {want.shape}")
