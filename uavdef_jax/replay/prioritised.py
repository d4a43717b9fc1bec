"""A functional prioritised experience replay buffer (PER, Schaul et al. 2016).

Slot `i` of a buffer holds one transition and a raw priority `p_i > 0` (for PER, |TD error| +
eps, set by the caller). Its sampling probability is

    P(i) = (mu * p_i**alpha + b) / sum_j (mu * p_j**alpha + b)        (j over filled slots)

and a sampled transition gets the importance weight `w_i = (size * P(i))**-beta`, divided by
the largest weight of its batch. `mu = 1, b = 0` is the usual PER; `b > 0` mixes in uniform
sampling. A sum tree (`uavdef_jax.replay.sum_tree`) holds `mu * p**alpha + b` per filled slot
and exactly 0 per empty one.

`make_prioritised_replay` returns a `Replay`: pure functions bound to a static configuration.
The buffer is a ring: each `add` writes a whole batch at `insert_position`, wrapping around
modulo `capacity` and overwriting the oldest transitions (and their priorities).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from uavdef_jax.replay import sum_tree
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
from uavdef_jax.tracing import is_concrete


def _validate_exponents(alpha: float, mu: float, b: float) -> None:
    """Raise ValueError naming the argument unless alpha >= 0, mu > 0, b >= 0 are finite
    and a priority of 1 gets a positive, finite float32 tree value mu + b (concrete
    values only).
    """
    for name, value in (("alpha", alpha), ("mu", mu), ("b", b)):
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise ValueError(f"{name} must be a real number, got {value!r}")
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value}")
    if alpha < 0:
        raise ValueError(f"alpha must be >= 0, got {alpha}")
    if mu <= 0:
        raise ValueError(f"mu must be > 0, got {mu}")
    if b < 0:
        raise ValueError(f"b must be >= 0, got {b}")
    with np.errstate(over="ignore"):
        value = np.float32(mu) + np.float32(b)
    if not (np.isfinite(value) and value > 0):
        raise ValueError(f"mu and b give a priority of 1 the float32 tree value {value}: "
                         "every probability would be zero or undefined")


def make_prioritised_replay(capacity: int, add_batch_size: int, sample_batch_size: int,
                            alpha: float = 0.6, mu: float = 1.0, b: float = 0.0) -> Replay:
    """A prioritised replay buffer of `capacity` transitions.

    Args:
        capacity: number of slots (any int >= 1; the tree pads to a power of two).
        add_batch_size: transitions per `add`, in [1, capacity].
        sample_batch_size: transitions per `sample`, >= 1.
        alpha: priority exponent (0: uniform over filled slots).
        mu, b: the tree value of priority p is `mu * p**alpha + b`; mu > 0, b >= 0.
        alpha, mu and b may be traced (a sweep): they are then not validated.

    See `Replay` for the functions. Sampling is stratified: the total is cut into
    sample_batch_size equal strata and one uniform target is drawn in each, then found by a
    sum-tree descent that only reaches slots with a positive tree value (never an empty one).
    Priorities must be finite and > 0: a slot whose `mu * p**alpha + b` is (or underflows to)
    0 stays filled but is never sampled. Sampling an empty buffer is undefined.

    `add` scatters the batch's rows, priorities and tree values and recomputes the parents of
    the written run (`sum_tree.set_run`). `update_priorities` applies its K writes in order in
    one `lax.fori_loop` (the priority, the leaf and its lowest ancestors as scalar updates,
    which on CPU beats sorting to deduplicate), then rebuilds the top of the tree
    (`sum_tree.rebuild_top`); no tree node is ever updated by a delta, so nothing drifts.
    """
    validate_sizes(capacity, add_batch_size, sample_batch_size)
    if all(is_concrete(value) for value in (alpha, mu, b)):  # else traced: a sweep's
        _validate_exponents(alpha, mu, b)  # members were validated as configs
        alpha, mu, b = float(alpha), float(mu), float(b)

    def tree_value(priority: jax.Array) -> jax.Array:
        return mu * jnp.power(priority, jnp.float32(alpha)) + b

    def init(example_item: PyTree) -> ReplayState:
        return ReplayState(
            experience=init_experience(example_item, capacity),
            priorities=jnp.zeros(capacity, jnp.float32), sum_tree=sum_tree.init(capacity),
            max_priority=jnp.float32(1.0), insert_position=jnp.int32(0), size=jnp.int32(0))

    def add(state: ReplayState, batch: PyTree, priorities: jax.Array | None = None
            ) -> ReplayState:
        start = state.insert_position
        state, slots = write_ring(state, batch, add_batch_size, capacity)
        if priorities is None:
            priorities = jnp.broadcast_to(state.max_priority, (add_batch_size,))
            max_priority = state.max_priority
        else:
            priorities = jnp.asarray(priorities, jnp.float32).reshape(add_batch_size)
            max_priority = jnp.maximum(state.max_priority, jnp.max(priorities))
        return state.replace(
            priorities=state.priorities.at[slots].set(priorities, unique_indices=True),
            sum_tree=sum_tree.set_run(state.sum_tree, start, tree_value(priorities), capacity),
            max_priority=max_priority)

    def sample(state: ReplayState, key: jax.Array, beta: Any) -> ReplaySample:
        root = sum_tree.total(state.sum_tree)
        strata = jnp.arange(sample_batch_size, dtype=jnp.float32)
        uniform = jax.random.uniform(key, (sample_batch_size,), jnp.float32)
        targets = (strata + uniform) * (root / sample_batch_size)
        slots, value = sum_tree.find(state.sum_tree, targets)
        # A guard for corrupted states only: the descent never reaches an empty slot.
        slots = jnp.clip(slots, 0, jnp.maximum(state.size - 1, 0))
        log_weights = -jnp.asarray(beta, jnp.float32) * jnp.log(value)
        return ReplaySample(
            indices=slots,
            experience=jax.tree.map(lambda store: store[slots], state.experience),
            probabilities=value / root,
            weights=jnp.exp(log_weights - jnp.max(log_weights)))

    def update_priorities(state: ReplayState, indices: jax.Array, priorities: jax.Array
                          ) -> ReplayState:
        indices, priorities, valid = check_priority_update(state, indices, priorities)
        slots = jnp.where(valid, indices, 0)
        leaves_at = sum_tree.num_leaves(capacity) + slots

        # One loop carrying everything (a single chain of ops runs best on CPU), applying the
        # writes in order so that the last valid write to a slot wins.
        def write(k, carry):
            stored, tree, max_priority = carry
            priority = jnp.where(valid[k], priorities[k], stored[slots[k]])
            value = jnp.where(valid[k], tree_value(priorities[k]), tree[leaves_at[k]])
            return (lax.dynamic_update_index_in_dim(stored, priority, slots[k], 0),
                    sum_tree.write_leaf(tree, slots[k], value),
                    jnp.where(valid[k], jnp.maximum(max_priority, priorities[k]), max_priority))

        stored, tree, max_priority = lax.fori_loop(
            0, indices.shape[0], write, (state.priorities, state.sum_tree, state.max_priority))
        return state.replace(priorities=stored, sum_tree=sum_tree.rebuild_top(tree),
                             max_priority=max_priority)

    return Replay(init=init, add=add, sample=sample, update_priorities=update_priorities,
                  capacity=capacity, add_batch_size=add_batch_size,
                  sample_batch_size=sample_batch_size, alpha=alpha, mu=mu, b=b,
                  prioritised=True)
