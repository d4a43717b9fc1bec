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


def sample_reset_draws(key: jax.Array, params: EnvParams) -> ResetDraws:
    """Draw everything a reset needs (one uniform and one normal PRNG call)."""
    n = params.num_uavs
    key_uniform, key_normal = jax.random.split(key)
    uniforms = jax.random.uniform(key_uniform, (_num_reset_uniforms(n),))
    normals = jax.random.normal(key_normal, (2 * n,))
    return _reset_draws_from(uniforms, normals, n)


def sample_step_draws(key: jax.Array, params: EnvParams) -> StepDraws:
    """Draw everything a step (and its possible auto-reset) needs.

    Batched into one uniform [6N + 5] and one normal [4N] PRNG call: the draws
    of a reset are made on every step (under `vmap` both branches of an
    auto-reset are computed anyway), so their cost is kept to one call each.
    """
    n = params.num_uavs
    key_uniform, key_normal = jax.random.split(key)
    uniforms = jax.random.uniform(key_uniform, (n + _num_reset_uniforms(n),))
    normals = jax.random.normal(key_normal, (4 * n,))
    return StepDraws(
        detection_noise=normals[:2 * n].reshape(n, 2),
        kill_u=uniforms[:n],
        reset=_reset_draws_from(uniforms[n:], normals[2 * n:], n),
    )
