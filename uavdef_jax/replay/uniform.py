"""A uniform replay buffer with the prioritised buffer's interface, for ablations.

Same `Replay` functions and `ReplayState` as `make_prioritised_replay`, so a trainer can swap
one for the other: `sample` draws slots uniformly (with replacement) from the filled ones,
with probabilities 1 / size and weights 1; priorities passed to `add` and
`update_priorities` only feed `max_priority` (kept for logging), and the state holds no
per-slot priorities or tree (`priorities` and `sum_tree` are one-element
placeholders: checkpoint formats such as orbax cannot store empty arrays).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from uavdef_jax.replay.ring import (
    PyTree,
    Replay,
    ReplaySample,
    ReplayState,
    check_priority_update,
    init_experience,
    validate_sizes,
    write_ring,
)


def make_uniform_replay(capacity: int, add_batch_size: int, sample_batch_size: int) -> Replay:
    """A uniform replay buffer of `capacity` transitions (see `Replay` for the functions).

    Args:
        capacity: number of slots, >= 1.
        add_batch_size: transitions per `add`, in [1, capacity].
        sample_batch_size: transitions per `sample`, >= 1.
    """
    validate_sizes(capacity, add_batch_size, sample_batch_size)

    def init(example_item: PyTree) -> ReplayState:
        return ReplayState(
            experience=init_experience(example_item, capacity),
            priorities=jnp.zeros(1, jnp.float32), sum_tree=jnp.zeros(1, jnp.float32),
            max_priority=jnp.float32(1.0), insert_position=jnp.int32(0), size=jnp.int32(0))

    def add(state: ReplayState, batch: PyTree, priorities: jax.Array | None = None
            ) -> ReplayState:
        state, _ = write_ring(state, batch, add_batch_size, capacity)
        if priorities is None:
            return state
        priorities = jnp.asarray(priorities, jnp.float32).reshape(add_batch_size)
        return state.replace(max_priority=jnp.maximum(state.max_priority, jnp.max(priorities)))

    def sample(state: ReplayState, key: jax.Array, beta: Any) -> ReplaySample:
        del beta  # every weight is 1
        size = jnp.maximum(state.size, 1)
        slots = jax.random.randint(key, (sample_batch_size,), 0, size, jnp.int32)
        return ReplaySample(
            indices=slots,
            experience=jax.tree.map(lambda store: store[slots], state.experience),
            probabilities=jnp.broadcast_to(1.0 / size.astype(jnp.float32), slots.shape),
            weights=jnp.ones(sample_batch_size, jnp.float32))

    def update_priorities(state: ReplayState, indices: jax.Array, priorities: jax.Array
                          ) -> ReplayState:
        _, priorities, valid = check_priority_update(state, indices, priorities)
        return state.replace(max_priority=jnp.maximum(
            state.max_priority, jnp.max(jnp.where(valid, priorities, -jnp.inf))))

    return Replay(init=init, add=add, sample=sample, update_priorities=update_priorities,
                  capacity=capacity, add_batch_size=add_batch_size,
                  sample_batch_size=sample_batch_size, alpha=0.0, mu=1.0, b=0.0,
                  prioritised=False)
