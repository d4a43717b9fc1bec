"""Bounded array specs for observations and actions."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


class Box(NamedTuple):
    """A box of arrays: `shape`, `dtype`, element-wise `low` and `high` (broadcastable)."""

    low: np.ndarray | jax.Array
    high: np.ndarray | jax.Array
    shape: tuple[int, ...]
    dtype: np.dtype

    def sample(self, key: jax.Array) -> jax.Array:
        """Uniform sample; requires finite bounds."""
        if isinstance(self.low, np.ndarray) and not (
            np.all(np.isfinite(self.low)) and np.all(np.isfinite(self.high))
        ):
            raise ValueError("Box.sample needs finite low and high")
        return jax.random.uniform(
            key, self.shape, self.dtype, jnp.asarray(self.low), jnp.asarray(self.high)
        )

    def contains(self, x: jax.Array) -> jax.Array:
        """True when `x` has this shape and lies within the bounds."""
        if tuple(x.shape) != self.shape:
            return jnp.asarray(False)
        return jnp.all((x >= self.low) & (x <= self.high))
