"""Small vector helpers shared by the env modules (last axis = x, y)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

EPS = 1e-6


def norm(x: jax.Array) -> jax.Array:
    """Euclidean norm over the last axis."""
    return jnp.sqrt(dot(x, x))


def dot(a: jax.Array, b: jax.Array) -> jax.Array:
    """Dot product over a last axis of size 2 (written out: faster than a reduction)."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def unit(x: jax.Array) -> jax.Array:
    """`x / |x|`, mapping the zero vector to zero."""
    return x / jnp.maximum(norm(x), EPS)[..., None]


def heading(v: jax.Array) -> jax.Array:
    """Unit direction of a velocity, `(1, 0)` for a (near-)zero velocity."""
    speed = norm(v)[..., None]
    return jnp.where(speed > EPS, v / jnp.maximum(speed, EPS), jnp.array([1.0, 0.0]))


def rotate_90(u: jax.Array) -> jax.Array:
    """Rotate vectors by +90 degrees: (x, y) -> (-y, x)."""
    return jnp.stack([-u[..., 1], u[..., 0]], axis=-1)


def outside_field(pos: jax.Array, field_size: jax.Array) -> jax.Array:
    """True where a position lies strictly outside [0, field_size]^2."""
    outside = (pos < 0.0) | (pos > field_size)
    return outside[..., 0] | outside[..., 1]
