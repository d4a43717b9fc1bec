"""Every random draw of the model, as explicit arrays.

The physics consumes these draws and never touches a PRNG key itself, so an
independent implementation (the NumPy reference) fed the same draws must
produce the same episode. Uniform draws lie in [0, 1), normal draws are
standard N(0, 1); how each maps to the model is documented per field and in
docs/model.md ("Random draws").
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.extend.random import threefry_2x32, threefry_prng_impl

from uavdef_jax.env.params import EnvParams


class ResetDraws(NamedTuple):
    """Draws that define one new episode (N = num_uavs)."""

    target_u: jax.Array  # [2] target spawn: low + u * (high - low)
    uav_side_u: jax.Array  # [N] < 0.5: spawn left of the target, else right
    uav_offset_u: jax.Array  # [N, 2] gap fraction (x) and height fraction (y)
    uav_speed_u: jax.Array  # [N] speed_min + u * (speed_max - speed_min)
    uav_heading_u: jax.Array  # [N] heading = u * uav_spawn_heading_max
    enemy_u: jax.Array  # [2] enemy spawn: low + u * (high - low)
    guidance_u: jax.Array  # [] < collision_course_prob: collision course
    detection_noise: jax.Array  # [N, 2] first detection noise, in sigmas


class StepDraws(NamedTuple):
    """Draws consumed by one step, including those of a possible auto-reset."""

    detection_noise: jax.Array  # [N, 2] detection noise, in sigmas
    kill_u: jax.Array  # [N] a shot kills when kill_u < kill probability
    reset: ResetDraws  # used only when the episode ends this step


def _num_reset_uniforms(num_uavs: int) -> int:
    return 5 * num_uavs + 5


def _reset_draws_from(uniforms: jax.Array, normals: jax.Array, num_uavs: int) -> ResetDraws:
    """Slice flat uniform [5N + 5] and normal [2N] vectors into ResetDraws."""
    n = num_uavs
    return ResetDraws(
        target_u=uniforms[0:2],
        uav_side_u=uniforms[2:2 + n],
        uav_offset_u=uniforms[2 + n:2 + 3 * n].reshape(n, 2),
        uav_speed_u=uniforms[2 + 3 * n:2 + 4 * n],
        uav_heading_u=uniforms[2 + 4 * n:2 + 5 * n],
        enemy_u=uniforms[2 + 5 * n:4 + 5 * n],
        guidance_u=uniforms[4 + 5 * n],
        detection_noise=normals.reshape(n, 2),
    )


def random_words(key: jax.Array, count: int) -> jax.Array:
    """`count` random uint32 words [count] from one PRNG key, in the key's own implementation.

    A threefry key (JAX's default) hashes the counters 0..count-1 with Threefry-2x32
    and keeps both output words of every block: ceil(count / 2) blocks, as
    `jax.random.bits` does with `jax_threefry_partitionable` off, where the default
    partitionable `jax.random.bits` spends a whole block on each word. Any other
    impl (`jax.random.key(seed, impl="rbg")`, "unsafe_rbg", "philox2x32", ...)
    gives `jax.random.bits` of that impl. Raw uint32 keys (`jax.random.PRNGKey`)
    count as keys of the default impl.
    """
    if not jnp.issubdtype(key.dtype, jax.dtypes.prng_key):
        key = jax.random.wrap_key_data(key)
    if str(jax.random.key_impl(key)) == threefry_prng_impl.name:
        return threefry_2x32(jax.random.key_data(key), jnp.arange(count, dtype=jnp.uint32))
    return jax.random.bits(key, (count,), jnp.uint32)


def _uniforms_and_normals(key: jax.Array, num_uniforms: int, num_normals: int):
    """One call of the key's generator for everything: uniforms in [0, 1) and standard normals.

    Uniforms take the top 23 bits of a word as the mantissa of a float in
    [1, 2), minus 1 (as `jax.random.uniform` does); normals are
    `sqrt(2) erfinv(2u - 1)` of further uniforms (as `jax.random.normal` does).
    Returns uniforms [num_uniforms] and normals [num_normals], float32.
    """
    bits = random_words(key, num_uniforms + num_normals)
    mantissa = (bits >> 9) | jnp.uint32(0x3F800000)
    uniforms = jax.lax.bitcast_convert_type(mantissa, jnp.float32) - 1.0
    lowest = jnp.nextafter(jnp.float32(-1.0), jnp.float32(0.0))
    symmetric = jnp.maximum(2.0 * uniforms[num_uniforms:] - 1.0, lowest)
    return uniforms[:num_uniforms], jnp.sqrt(2.0) * jax.lax.erf_inv(symmetric)


def sample_reset_draws(key: jax.Array, params: EnvParams) -> ResetDraws:
    """Draw everything a reset needs."""
    n = params.num_uavs
    uniforms, normals = _uniforms_and_normals(key, _num_reset_uniforms(n), 2 * n)
    return _reset_draws_from(uniforms, normals, n)


def sample_step_draws(key: jax.Array, params: EnvParams) -> StepDraws:
    """Draw everything a step (and its possible auto-reset) needs.

    The draws of a reset are made on every step (under `vmap` both branches of
    an auto-reset are computed anyway); all come from one call of the key's
    generator (`random_words`), whose cost dominates: 10N + 5 32-bit words per
    env step, 5N + 3 Threefry blocks with a default key.
    """
    n = params.num_uavs
    uniforms, normals = _uniforms_and_normals(key, n + _num_reset_uniforms(n), 4 * n)
    return StepDraws(
        detection_noise=normals[:2 * n].reshape(n, 2),
        kill_u=uniforms[:n],
        reset=_reset_draws_from(uniforms[n:], normals[2 * n:], n),
    )
