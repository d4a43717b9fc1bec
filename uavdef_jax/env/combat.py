"""Attacks of the UAVs and the enemy's impact on the target (MODEL.md, steps 3-4)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.geometry import dot, norm
from uavdef_jax.env.params import EnvParams


def kill_probability(distance: jax.Array, params: EnvParams) -> jax.Array:
    """Probability that one shot from `distance` destroys the enemy (eq. 10, scaled)."""
    scaled = distance / params.kill_distance_scale
    return jnp.clip(params.kill_prob_max - params.kill_prob_coef * scaled**2, 0.0, 1.0)


def resolve_attacks(
    enemy_distance: jax.Array,
    crashed: jax.Array,
    cooldown: jax.Array,
    kill_u: jax.Array,
    params: EnvParams,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Fire every ready, flying UAV in range; draw the kills.

    Args:
        enemy_distance: [N] true UAV-enemy distances after the move.
        crashed: [N] bool.
        cooldown: [N] int32 cycles until each UAV may fire.
        kill_u: [N] uniform draws; a shot kills when below its kill probability.

    Returns:
        fired [N] bool, kills [N] bool, the new cooldown [N] int32.
    """
    fired = (~crashed) & (enemy_distance < params.attack_radius) & (cooldown == 0)
    kills = fired & (kill_u < kill_probability(enemy_distance, params))
    new_cooldown = jnp.where(fired, params.attack_cooldown - 1, jnp.maximum(cooldown - 1, 0))
    return fired, kills, new_cooldown.astype(jnp.int32)


def swept_impact(
    enemy_before: jax.Array,
    target_before: jax.Array,
    enemy_after: jax.Array,
    target_after: jax.Array,
    hit_radius: jax.Array,
) -> jax.Array:
    """True when the enemy passes within `hit_radius` of the target during the step.

    Both move linearly within a cycle, so the closest approach is that of the
    relative position `r(t) = r0 + t (r1 - r0)` for t in [0, 1].
    """
    r0 = enemy_before - target_before
    dr = (enemy_after - target_after) - r0
    t = jnp.clip(-dot(r0, dr) / jnp.maximum(dot(dr, dr), 1e-12), 0.0, 1.0)
    return norm(r0 + t * dr) <= hit_radius
