"""The staging filter: keep a priority-weighted subset of a staged batch of transitions.

The trainer computes the |TD| errors of a staged batch, keeps a fixed number of its
transitions with `select_by_priority` (which favours large errors) and drops the rest before
they reach the replay buffer.
"""

from __future__ import annotations

import math
import numbers

import jax
import jax.numpy as jnp
from jax import lax

from uavdef_jax.tracing import is_concrete


def select_by_priority(key: jax.Array, priorities: jax.Array, num_keep: int, alpha: float
                       ) -> jax.Array:
    """Draw `num_keep` distinct indices of `priorities` without replacement.

    The draw is sequential sampling with probabilities proportional to `priorities**alpha`
    among the indices not drawn yet, done in one shot with the Gumbel-top-k trick: the
    indices of the `num_keep` largest keys `alpha * log(p_i) + g_i`, g_i iid standard Gumbel.
    The first index is therefore drawn with probability p_i**alpha / sum_j p_j**alpha.

    Args:
        key: a PRNG key.
        priorities: [S] float32, finite and >= 0 (e.g. |TD| errors). Zero priorities are
            drawn only after every positive one, in uniformly random order among themselves
            (a second top-k on the Gumbel draws of the zeros alone).
        num_keep: static int in [1, S].
        alpha: exponent >= 0 (0: uniform without replacement); may be traced.

    Returns:
        [num_keep] int32 distinct indices into `priorities`, in draw order.
    """
    priorities = jnp.asarray(priorities, jnp.float32)
    if priorities.ndim != 1:
        raise ValueError(f"priorities must be [S], got shape {priorities.shape}")
    size = priorities.shape[0]
    if isinstance(num_keep, bool) or not isinstance(num_keep, numbers.Integral):
        raise ValueError(f"num_keep must be an int, got {num_keep!r}")
    if not 1 <= num_keep <= size:
        raise ValueError(f"num_keep must be in [1, {size}], got {num_keep}")
    if is_concrete(alpha) and not (math.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"alpha must be finite and >= 0, got {alpha}")
    gumbel = jax.random.gumbel(key, (size,), jnp.float32)
    positive = priorities > 0
    keys = alpha * jnp.log(jnp.where(positive, priorities, 1.0)) + gumbel
    by_priority = lax.top_k(jnp.where(positive, keys, -jnp.inf), num_keep)[1]
    zeros_shuffled = lax.top_k(jnp.where(positive, -jnp.inf, gumbel), num_keep)[1]
    rank = jnp.arange(num_keep, dtype=jnp.int32)
    num_positive = jnp.sum(positive, dtype=jnp.int32)
    after_positives = zeros_shuffled[jnp.clip(rank - num_positive, 0, num_keep - 1)]
    return jnp.where(rank < num_positive, by_priority, after_positives).astype(jnp.int32)
