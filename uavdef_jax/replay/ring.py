"""The ring buffer under both replay buffers: its state, its sample, its interface.

`ReplayState` holds the stored items with a leading [capacity] axis; `write_ring`
writes a batch at the insert position, wrapping around modulo `capacity` and
overwriting the oldest items. `Replay` is the interface that
`make_prioritised_replay` and `make_uniform_replay` both return.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from uavdef_jax.replay import sum_tree

PyTree = Any


@struct.dataclass
class ReplayState:
    """A replay buffer's contents; a pytree (jit/scan/vmap it, donate it to `add`).

    experience: the stored transitions, the pytree of `init`'s example with a leading
        [capacity] axis on every leaf (slots past `size` hold zeros or stale data).
    priorities: [capacity] float32, the raw priority p_i of each slot (0 where empty). The
        uniform buffer keeps none: shape [0].
    sum_tree: float32 [2 * L] (L the next power of two >= capacity), the tree of
        `mu * p**alpha + b` over the slots (see `sum_tree`). The uniform buffer: shape [0].
    max_priority: [] float32, the running max of every priority ever set; starts at 1.0.
    insert_position: [] int32, the slot the next `add` writes first.
    size: [] int32, the number of filled slots, at most capacity.
    """

    experience: PyTree
    priorities: jax.Array
    sum_tree: jax.Array
    max_priority: jax.Array
    insert_position: jax.Array
    size: jax.Array


@struct.dataclass
class ReplaySample:
    """A sampled batch of S transitions.

    indices: [S] int32 slots, to pass back to `update_priorities`.
    experience: the transitions, the stored pytree with leading axis [S].
    probabilities: [S] float32, P(i) of each sampled slot (1 / size for the uniform buffer).
    weights: [S] float32 importance weights `(size * P(i))**-beta / max over the batch`, in
        (0, 1] with maximum 1 (all 1 for the uniform buffer).
    """

    indices: jax.Array
    experience: PyTree
    probabilities: jax.Array
    weights: jax.Array


class Replay(NamedTuple):
    """A replay buffer: pure functions plus the static configuration they are bound to.

    init(example_item) -> ReplayState: an empty buffer; `example_item` is any pytree of
        arrays for ONE transition (no batch axis); only its shapes and dtypes are used.
    add(state, batch, priorities=None) -> ReplayState: write `batch` (the item pytree with
        leading axis add_batch_size; leaves are cast to the stored dtypes) at
        insert_position, wrapping around. `priorities` [add_batch_size] raw p (> 0), or None to
        give every new item the current max_priority.
    sample(state, key, beta) -> ReplaySample: sample_batch_size slots (with replacement);
        `beta` a float or traced scalar. The buffer must not be empty.
    update_priorities(state, indices, priorities) -> ReplayState: set the raw priorities
        [K] float32 (> 0) of the slots [K] int32, K any static size, applied in array order:
        for a slot listed several times the LAST occurrence wins. Indices outside [0, size)
        are ignored.
    """

    init: Callable[[PyTree], ReplayState]
    add: Callable[..., ReplayState]
    sample: Callable[[ReplayState, jax.Array, Any], ReplaySample]
    update_priorities: Callable[[ReplayState, jax.Array, jax.Array], ReplayState]
    capacity: int
    add_batch_size: int
    sample_batch_size: int
    alpha: float
    mu: float
    b: float
    prioritised: bool


def validate_sizes(capacity: int, add_batch_size: int, sample_batch_size: int) -> None:
    """Raise ValueError naming the argument unless 1 <= add_batch_size <= capacity and
    sample_batch_size >= 1 (all Python ints)."""
    for name, value in (("capacity", capacity), ("add_batch_size", add_batch_size),
                        ("sample_batch_size", sample_batch_size)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{name} must be an int, got {value!r}")
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if add_batch_size > capacity:
        raise ValueError(f"add_batch_size must be <= capacity ({capacity}), got {add_batch_size}")


def check_batch(batch: PyTree, add_batch_size: int) -> None:
    """Raise ValueError unless every leaf of `batch` has leading axis add_batch_size."""
    for leaf in jax.tree.leaves(batch):
        shape = jnp.shape(leaf)
        if not shape or shape[0] != add_batch_size:
            raise ValueError(f"every leaf of batch needs leading axis add_batch_size "
                             f"({add_batch_size}), got shape {shape}")


def write_ring(state: ReplayState, batch: PyTree, add_batch_size: int, capacity: int
               ) -> tuple[ReplayState, jax.Array]:
    """`state` with `batch` written at the ring position (which advances) and the size grown.

    Returns the new state and the slots written, int32 [add_batch_size].
    """
    check_batch(batch, add_batch_size)
    slots = sum_tree.ring_slots(state.insert_position, add_batch_size, capacity)
    return state.replace(
        experience=write_experience(state.experience, batch, slots),
        insert_position=(state.insert_position + add_batch_size) % capacity,
        size=jnp.minimum(state.size + add_batch_size, capacity)), slots


def check_priority_update(state: ReplayState, indices: Any, priorities: Any
                          ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(indices int32 [K], priorities float32 [K], valid [K]: index in [0, size))."""
    indices = jnp.asarray(indices, jnp.int32)
    priorities = jnp.asarray(priorities, jnp.float32)
    if indices.ndim != 1 or priorities.shape != indices.shape:
        raise ValueError(f"indices and priorities must both be [K], got {indices.shape} "
                         f"and {priorities.shape}")
    return indices, priorities, (indices >= 0) & (indices < state.size)


def init_experience(example_item: PyTree, capacity: int) -> PyTree:
    """Zeros with a leading [capacity] axis for every leaf of `example_item`."""
    return jax.tree.map(lambda x: jnp.zeros((capacity, *jnp.shape(x)), jnp.result_type(x)),
                        example_item)


def write_experience(experience: PyTree, batch: PyTree, slots: jax.Array) -> PyTree:
    """Scatter the rows of `batch` into the distinct `slots` [B] of `experience`.

    Measured on CPU for 20480 rows of 72 floats into 2**20: one row scatter is within ~5% of a
    `dynamic_update_slice`, which cannot wrap around without a second (masked) pass or a
    `lax.cond` that copies the storage.
    """
    return jax.tree.map(
        lambda store, rows: store.at[slots].set(rows.astype(store.dtype), unique_indices=True),
        experience, batch)
