"""Motion of the UAVs, the enemy and the target over one cycle (MODEL.md, steps 1-2)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.geometry import EPS, dot, heading, norm, rotate_90, unit
from uavdef_jax.env.params import EnvParams

PURE_PURSUIT = 0
COLLISION_COURSE = 1


def sanitize_actions(action: jax.Array, params: EnvParams) -> tuple[jax.Array, jax.Array]:
    """Zero the actions of UAVs with a NaN/inf component, then clip to the bounds.

    Args:
        action: [N, 2] requested (a_par, a_perp) in units/s^2.

    Returns:
        clipped [N, 2] accelerations and the number of UAVs whose action was
        non-finite ([] int32).
    """
    valid = jnp.all(jnp.isfinite(action), axis=-1)
    action = jnp.where(valid[:, None], action, 0.0)
    bound = jnp.stack([params.accel_tangential_max, params.accel_normal_max])
    return jnp.clip(action, -bound, bound), jnp.sum(~valid).astype(jnp.int32)


def move_uavs(
    pos: jax.Array, vel: jax.Array, accel: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """Apply tangential/normal accelerations, clamp the speed, integrate positions.

    Args:
        pos, vel: [N, 2] positions and velocities before the step.
        accel: [N, 2] clipped (a_par, a_perp).

    Returns:
        new positions and velocities, [N, 2] each.
    """
    tangent = heading(vel)
    normal = rotate_90(tangent)
    wish = vel + params.dt * (accel[:, :1] * tangent + accel[:, 1:] * normal)
    speed = norm(wish)[:, None]
    direction = jnp.where(speed > EPS, wish / jnp.maximum(speed, EPS), tangent)
    new_vel = jnp.clip(speed, params.uav_speed_min, params.uav_speed_max) * direction
    return pos + params.dt * new_vel, new_vel


def enemy_velocity(
    enemy_pos: jax.Array, target_pos: jax.Array, guidance: jax.Array, params: EnvParams
) -> jax.Array:
    """Velocity [2] of the enemy under its guidance law (0 pursuit, 1 collision course)."""
    line_of_sight = unit(target_pos - enemy_pos)
    lateral = rotate_90(line_of_sight)
    target_velocity = jnp.asarray(params.target_velocity)
    sin_lead = jnp.clip(dot(target_velocity, lateral) / params.enemy_speed, -1.0, 1.0)
    collision_heading = jnp.sqrt(1.0 - sin_lead**2) * line_of_sight + sin_lead * lateral
    direction = jnp.where(guidance == COLLISION_COURSE, collision_heading, line_of_sight)
    return params.enemy_speed * direction


def move_enemy_and_target(
    enemy_pos: jax.Array, target_pos: jax.Array, guidance: jax.Array, params: EnvParams
) -> tuple[jax.Array, jax.Array]:
    """Advance the enemy (guided at the target's current position) and the target."""
    velocity = enemy_velocity(enemy_pos, target_pos, guidance, params)
    new_enemy = enemy_pos + params.dt * velocity
    new_target = target_pos + params.dt * jnp.asarray(params.target_velocity)
    return new_enemy, new_target
