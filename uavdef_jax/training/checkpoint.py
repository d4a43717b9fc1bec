"""Checkpoints of a training run (orbax-checkpoint), in `<run_dir>/checkpoints/<chunk>`.

A checkpoint holds three items:
- ``state``: the whole `TrainState` (networks, optimiser states, replay
  buffer, env states, PRNG key, counters), enough to continue bit for bit;
- ``policy``: the actor parameters alone, for evaluation;
- ``meta``: JSON with the resolved config, the chunk count, the wall time and a
  checksum of every array of ``state`` and ``policy``.

Orbax writes each checkpoint to a temporary directory and renames it when it
is complete, so a process killed mid-save leaves no half checkpoint behind (the
temporary directory is removed when the run resumes). Orbax does not notice
flipped bits in its data files; the checksums do (`verify_checksums`). Every
failure to find, read or write one raises `CheckpointError` with the reason.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

from uavdef_jax.config import Config, computation_dict, config_differences
from uavdef_jax.rundir import BEST_POLICY_DIR, CHECKPOINT_DIR, path_is_dir

BEST = "best"  # `--checkpoint best`: the policy with the highest greedy success so far
TEMPORARY_SUFFIX = ".orbax-checkpoint-tmp"  # how orbax names a checkpoint being written
ERROR_CHARS = 400  # orbax and TensorStore errors run to pages; the user sees their start
# The meta of a training checkpoint: what a resume reads, and of which JSON type.
CONFIG_META = {"config": (Mapping,)}
TRAINING_META = {"chunks": (int,), "wall_time_s": (int, float),
                 "best_greedy_success": (int, float), **CONFIG_META}


class CheckpointError(RuntimeError):
    """A checkpoint is missing, partial, corrupt, unreadable, unwritable or from another
    config."""


def _brief(error: BaseException) -> str:
    """`error`'s message on one line, without TensorStore's appendix, cut to its start
    and end when long."""
    text = " ".join(str(error).split()) or type(error).__name__
    text = text.split(" See full TensorStore details")[0]
    if len(text) <= ERROR_CHARS:
        return text
    head = ERROR_CHARS // 3  # the operation; the end holds the OS's reason
    return f"{text[:head]} ... {text[head - ERROR_CHARS:]}"


def _key_data(state: Any) -> Any:
    """`state` with its typed PRNG key as raw uint32 data (orbax stores plain arrays)."""
    return state.replace(key=jax.random.key_data(state.key))


def _wrap_key(state: Any) -> Any:
    return state.replace(key=jax.random.wrap_key_data(state.key))


def _manager(run_dir: Path, create: bool, subdir: str = CHECKPOINT_DIR,
             max_to_keep: int | None = None) -> ocp.CheckpointManager:
    """A manager of `<run_dir>/<subdir>`; one that writes (`create`) first removes the
    temporary directories of saves that a killed process left unfinished."""
    options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, create=create,
                                           cleanup_tmp_directories=create)
    return ocp.CheckpointManager((run_dir / subdir).absolute(), options=options)


# A checksum is two 32-bit sums over an array's bits, taken as one uint32 word per
# element (elements of 1 or 2 bytes widened, bools as 0/1): sum_i w_i (2i + 1), which
# changes with any change to one element (odd weights are invertible mod 2^32), and
# sum_i mix(w_i ^ mix(i)), which mixes each word with its position so that changes to
# several elements practically never cancel in both. `mix` is MurmurHash3's finaliser.
# Arrays on this host are summed by NumPy in blocks (nothing to compile); arrays spread
# over several processes by the same sums under `jit`.
CHECKSUM_BLOCK = 1 << 22  # words per NumPy block: bounds the temporary memory


def _mix(words, uint32=np.uint32):
    """MurmurHash3's 32-bit finaliser: every input bit flips about half the output bits."""
    words = words ^ (words >> uint32(16))
    words = words * uint32(0x85EBCA6B)
    words = words ^ (words >> uint32(13))
    words = words * uint32(0xC2B2AE35)
    return words ^ (words >> uint32(16))


def _host_words(leaf: np.ndarray) -> np.ndarray:
    flat = np.ascontiguousarray(leaf).ravel()
    if flat.dtype == np.bool_:
        return flat.astype(np.uint32)
    if flat.dtype.itemsize < 4:
        return flat.view({1: np.uint8, 2: np.uint16}[flat.dtype.itemsize]).astype(np.uint32)
    return flat.view(np.uint32)


def _host_checksum(leaf: np.ndarray) -> tuple[int, int]:
    words = _host_words(leaf)
    first = second = np.uint32(0)
    with np.errstate(over="ignore"):
        for start in range(0, words.size, CHECKSUM_BLOCK):
            block = words[start:start + CHECKSUM_BLOCK]
            position = np.arange(start, start + block.size, dtype=np.uint32)
            first += np.sum(block * (np.uint32(2) * position + np.uint32(1)), dtype=np.uint32)
            second += np.sum(_mix(block ^ _mix(position)), dtype=np.uint32)
    return int(first), int(second)


def _device_words(leaf: jax.Array) -> jax.Array:
    if leaf.dtype == jnp.bool_:
        return leaf.astype(jnp.uint32).ravel()
    size = leaf.dtype.itemsize
    if size < 4:
        unsigned = {1: jnp.uint8, 2: jnp.uint16}[size]
        return jax.lax.bitcast_convert_type(leaf, unsigned).astype(jnp.uint32).ravel()
    return jax.lax.bitcast_convert_type(leaf, jnp.uint32).ravel()


@jax.jit
def _device_checksum(leaf: jax.Array) -> jax.Array:
    words = _device_words(leaf)
    position = jnp.arange(words.size, dtype=jnp.uint32)
    return jnp.stack([jnp.sum(words * (2 * position + 1), dtype=jnp.uint32),
                      jnp.sum(_mix(words ^ _mix(position, jnp.uint32), jnp.uint32),
                              dtype=jnp.uint32)])


def _checksum(leaf: Any) -> tuple[int, int]:
    if isinstance(leaf, jax.Array) and not leaf.is_fully_addressable:
        first, second = jax.device_get(_device_checksum(leaf))
        return int(first), int(second)
    return _host_checksum(np.asarray(leaf))


def tree_checksums(tree: Any) -> dict[str, str]:
    """``leaf path -> 16 hex digits``: the checksum of every array of `tree`."""
    return {jax.tree_util.keystr(path): "{:08x}{:08x}".format(*_checksum(leaf))
            for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def verify_checksums(path: Path, item: str, tree: Any, meta: dict[str, Any]) -> None:
    """Raise `CheckpointError` naming the arrays of `item` whose restored bits differ
    from the checksums saved in `meta` (checkpoints written without checksums pass)."""
    saved = meta.get("checksums", {}).get(item)
    if saved is None:
        return
    restored = tree_checksums(tree)
    corrupt = [name for name, value in restored.items() if saved.get(name) != value]
    if corrupt:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is corrupt: the data of {item!r} array(s) {corrupt} "
            f"do not match the checksums saved with it{_others_hint(path)}")


def _others_hint(path: Path) -> str:
    """Which other checkpoints of the same dir are left, to fall back to instead."""
    directory = path.parent
    others = sorted((p.name for p in directory.iterdir()
                     if p.is_dir() and p.name.isdigit() and p != path),
                    key=int) if directory.is_dir() else []
    if not others:
        return ""
    return (f"; the dir also holds checkpoint(s) {others}: delete {str(path)!r} to fall back "
            f"to {str(directory / others[-1])!r}")


def _save(run_dir: Path, subdir: str, chunk: int, max_to_keep: int,
          items: dict[str, Any]) -> None:
    """Save `items` as checkpoint `chunk` of `<run_dir>/<subdir>` (blocking).

    On any failure (a full disk, a dir that cannot be written) the partial save is
    removed, the earlier checkpoints are left as they were, and `CheckpointError`
    says so.
    """
    directory = run_dir / subdir
    try:
        with _manager(run_dir, create=True, subdir=subdir, max_to_keep=max_to_keep) as manager:
            if chunk in manager.all_steps():
                manager.delete(chunk)
            manager.save(chunk, args=ocp.args.Composite(**items), force=True)
            manager.wait_until_finished()
    except Exception as error:  # orbax and TensorStore raise many kinds
        for partial in directory.glob(f"{chunk}{TEMPORARY_SUFFIX}*"):
            shutil.rmtree(partial, ignore_errors=True)
        try:
            latest = latest_checkpoint(run_dir, subdir)
        except Exception:  # the dir may be unreadable too; the save's error is the news
            latest = None
        kept = (f"the latest complete one, {str(latest)!r}, is intact" if latest is not None
                else "there is no earlier complete one")
        raise CheckpointError(f"cannot write checkpoint {chunk} to {str(directory)!r}: "
                              f"{_brief(error)} ({kept})") from error


def save_checkpoint(run_dir: Path, chunk: int, state: Any, policy_params: Any,
                    meta: dict[str, Any], keep: int | None) -> None:
    """Write checkpoint number `chunk` (blocks until it is complete on disk), keeping
    the newest `keep` checkpoints (None: every one, to `prune_checkpoints` later).

    `policy_params` are the actor parameters saved as the ``policy`` item (the
    online actor, or its moving average). A checkpoint of the same number that
    an interrupted run already wrote is replaced (resuming is exact).
    """
    state = _key_data(state)
    meta = {**meta, "checksums": {"state": tree_checksums(state),
                                  "policy": tree_checksums(policy_params)}}
    _save(run_dir, CHECKPOINT_DIR, chunk, keep, {
        "state": ocp.args.StandardSave(state),
        "policy": ocp.args.StandardSave(policy_params),
        "meta": ocp.args.JsonSave(meta),
    })


def save_best_policy(run_dir: Path, chunk: int, actor_params: Any,
                     meta: dict[str, Any]) -> None:
    """Keep `actor_params` as the run's best policy (only the newest best is kept).

    A resumed run replays the chunks after its checkpoint; a best policy that
    the interrupted run already saved for `chunk` is replaced by the replayed one
    (the same parameters: resuming is exact).
    """
    meta = {**meta, "checksums": {"policy": tree_checksums(actor_params)}}
    _save(run_dir, BEST_POLICY_DIR, chunk, 1, {
        "policy": ocp.args.StandardSave(actor_params), "meta": ocp.args.JsonSave(meta)})


def prune_checkpoints(run_dir: Path, keep: int) -> None:
    """Delete all but the newest `keep` complete checkpoints of a run."""
    with _manager(run_dir, create=False) as manager:
        for step in sorted(manager.all_steps())[:-keep]:
            manager.delete(step)


def checkpoint_steps(run_dir: Path, subdir: str = CHECKPOINT_DIR) -> list[int]:
    """The chunks of a run's checkpoints, oldest first (saves that never finished are
    not among them)."""
    if not path_is_dir(run_dir / subdir):
        return []
    with _manager(run_dir, create=False, subdir=subdir) as manager:
        return sorted(manager.all_steps())


def checkpoint_path(run_dir: Path, chunk: int, subdir: str = CHECKPOINT_DIR) -> Path:
    """Where checkpoint `chunk` of a run lies."""
    return run_dir / subdir / str(chunk)


def latest_checkpoint(run_dir: Path, subdir: str = CHECKPOINT_DIR) -> Path | None:
    """Path of the newest complete checkpoint of a run, or None if there is none."""
    steps = checkpoint_steps(run_dir, subdir)
    return checkpoint_path(run_dir, steps[-1], subdir) if steps else None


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
                              f"this project: missing item(s) {missing}{_others_hint(path)}")


def read_meta(path: Path) -> dict[str, Any]:
    """The JSON metadata of a checkpoint: a JSON object, else `CheckpointError`."""
    _require_items(path, ("meta",))
    try:
        meta = ocp.Checkpointer(ocp.JsonCheckpointHandler()).restore(path.absolute() / "meta")
    except Exception as error:  # orbax raises many kinds; all mean the same to the user
        raise CheckpointError(f"cannot read the metadata of checkpoint {str(path)!r} "
                              f"(corrupt or truncated): {_brief(error)}"
                              f"{_others_hint(path)}") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"the metadata of checkpoint {str(path)!r} is not a JSON object "
                              f"(it holds a {type(meta).__name__}): it is corrupt or not a "
                              f"checkpoint of this project{_others_hint(path)}")
    return meta


def require_meta(path: Path, meta: Mapping[str, Any],
                 fields: Mapping[str, Sequence[type]]) -> None:
    """Raise `CheckpointError` naming the keys of `fields` that `meta` (checkpoint
    `path`'s) lacks or holds with another JSON type (`TRAINING_META`: a resume's)."""
    wrong = [f"{name} (missing)" if name not in meta else
             f"{name}={meta[name]!r} (expected {' or '.join(t.__name__ for t in types)})"
             for name, types in fields.items()
             if name not in meta or isinstance(meta[name], bool)
             or not isinstance(meta[name], tuple(types))]
    if wrong:
        raise CheckpointError(f"the metadata of checkpoint {str(path)!r} is incomplete: "
                              f"{'; '.join(wrong)}{_others_hint(path)}")


def check_compatible(path: Path, config: Config,
                     fields: Mapping[str, Sequence[type]] = CONFIG_META) -> dict[str, Any]:
    """The checkpoint's metadata, after checking that it holds `fields` (`require_meta`)
    and was written with `config`."""
    meta = read_meta(path)
    require_meta(path, meta, fields)
    saved = computation_dict(meta["config"])
    expected = json.loads(json.dumps(computation_dict(config)))
    if saved != expected:
        differences = config_differences(saved, expected)
        raise CheckpointError(f"checkpoint {str(path)!r} comes from an incompatible config; "
                              f"differing keys: {differences}")
    return meta


def _shapes_by_path(tree: Any) -> dict[tuple[str, ...], tuple[int, ...]]:
    """The shape of every array of `tree` (arrays, `jax.ShapeDtypeStruct`s or orbax's
    array metadata) by its path of field names, keys and indices, all as strings: the
    form in which orbax stores a pytree of dataclasses, dicts and tuples."""
    def name(entry: Any) -> str:
        for field in ("key", "name", "idx"):
            if hasattr(entry, field):
                return str(getattr(entry, field))
        return str(entry)

    leaves = jax.tree_util.tree_flatten_with_path(tree, is_leaf=lambda x: hasattr(x, "shape"))[0]
    return {tuple(name(entry) for entry in leaf_path): tuple(leaf.shape)
            for leaf_path, leaf in leaves}


def _stored_shapes(path: Path, item: str) -> dict[tuple[str, ...], tuple[int, ...]] | None:
    """The shapes of item `item` of checkpoint `path` as its metadata gives them, or None
    where the metadata cannot be read (then the restore reports the damage)."""
    try:
        metadata = ocp.StandardCheckpointHandler().metadata(path.absolute() / item)
    except Exception:  # orbax raises many kinds; the restore names the damage
        return None
    return _shapes_by_path(getattr(metadata, "tree", metadata))


def _require_stored_shapes(path: Path, item: str, abstract: Any) -> None:
    """Raise `CheckpointError` if item `item` of checkpoint `path` holds arrays of other
    shapes than `abstract`'s, read from its metadata before any array is: orbax's restore
    into other shapes leaves reads pending on a closed event loop, which can take the
    process down later."""
    stored = _stored_shapes(path, item)
    if stored is None:
        return
    for leaf_path, shape in _shapes_by_path(abstract).items():
        if leaf_path in stored and stored[leaf_path] != shape:
            raise _shape_error(path, stored[leaf_path], shape,
                               f" (at {'/'.join(leaf_path)}): it comes from another config")


def _restore(path: Path, item: str, abstract: Any) -> Any:
    _require_items(path, (item,))
    _require_stored_shapes(path, item, abstract)
    try:
        return ocp.StandardCheckpointer().restore(path.absolute() / item, abstract)
    except Exception as error:  # orbax raises many kinds
        if "stored shape" in str(error) or "tree structures do not match" in str(error):
            raise CheckpointError(f"checkpoint {str(path)!r} holds {item!r} arrays of other "
                                  f"shapes than this config's: it comes from another config "
                                  f"({_brief(error)})") from None
        raise CheckpointError(f"cannot restore {item!r} from checkpoint {str(path)!r} "
                              f"(partial, truncated or corrupt): "
                              f"{_brief(error)}{_others_hint(path)}") from None


def restore_state(path: Path, template: Any) -> Any:
    """The `TrainState` of a checkpoint, shaped like `template` (a fresh state), its
    checksums verified."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, _key_data(template))
    restored = _restore(path, "state", abstract)
    _check_shapes(path, abstract, restored)
    verify_checksums(path, "state", restored, read_meta(path))
    return _wrap_key(restored)


def restore_policy(path: Path, template: Any) -> Any:
    """The actor parameters of a checkpoint, shaped like `template`, their checksums
    verified."""
    abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, template)
    restored = _restore(path, "policy", abstract)
    _check_shapes(path, abstract, restored)
    verify_checksums(path, "policy", restored, read_meta(path))
    return restored


def _check_shapes(path: Path, abstract: Any, restored: Any) -> None:
    for want, got in zip(jax.tree.leaves(abstract), jax.tree.leaves(restored), strict=True):
        if tuple(want.shape) != tuple(np.shape(got)):
            raise _shape_error(path, np.shape(got), want.shape)


def _shape_error(path: Path, stored: Sequence[int], needed: Sequence[int],
                 where: str = "") -> CheckpointError:
    return CheckpointError(f"checkpoint {str(path)!r} holds arrays of shape {tuple(stored)} "
                           f"where this config needs {tuple(needed)}{where}")


def tree_nbytes(tree: Any) -> int:
    """Bytes of the arrays of `tree` (arrays or `jax.ShapeDtypeStruct`s), uncompressed."""
    return sum(int(np.prod(leaf.shape)) * np.dtype(leaf.dtype).itemsize
               for leaf in jax.tree.leaves(tree))


def disk_bytes(path: Path) -> int:
    """Bytes of the files under `path` (0 if it does not exist)."""
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) if path.is_dir() else 0
