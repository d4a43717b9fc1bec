"""Initial state of an episode from its reset draws (docs/model.md, "Reset")."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.draws import ResetDraws
from uavdef_jax.env.dynamics import COLLISION_COURSE, PURE_PURSUIT
from uavdef_jax.env.geometry import norm
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.sensing import detect_enemy
from uavdef_jax.env.state import EnvState, as_float32


def _in_box(u: jax.Array, low: tuple[float, float], high: tuple[float, float]) -> jax.Array:
    low, high = jnp.asarray(low), jnp.asarray(high)
    return low + u * (high - low)


def initial_state(draws: ResetDraws, params: EnvParams, episode_index: jax.Array) -> EnvState:
    """Build the state of a new episode.

    Args:
        draws: the reset draws of this episode.
        params: env params.
        episode_index: [] int32 index of the new episode in its env slot.
    """
    target = _in_box(draws.target_u, params.target_spawn_low, params.target_spawn_high)
    gap = params.uav_spawn_gap_min + draws.uav_offset_u[:, 0] * (
        params.uav_spawn_gap_max - params.uav_spawn_gap_min
    )
    side = jnp.where(draws.uav_side_u < 0.5, -1.0, 1.0)
    uav_x = target[0] + side * gap
    uav_y = target[1] + (2.0 * draws.uav_offset_u[:, 1] - 1.0) * params.uav_spawn_half_height
    uav_pos = jnp.stack([uav_x, uav_y], axis=-1)
    speed = params.uav_speed_min + draws.uav_speed_u * (
        params.uav_speed_max - params.uav_speed_min
    )
    angle = draws.uav_heading_u * params.uav_spawn_heading_max
    uav_vel = speed[:, None] * jnp.stack([jnp.cos(angle), jnp.sin(angle)], axis=-1)
    enemy = _in_box(draws.enemy_u, params.enemy_spawn_low, params.enemy_spawn_high)
    guidance = jnp.where(
        draws.guidance_u < params.collision_course_prob, COLLISION_COURSE, PURE_PURSUIT
    ).astype(jnp.int32)
    return as_float32(EnvState(
        uav_pos=uav_pos,
        uav_vel=uav_vel,
        uav_cooldown=jnp.zeros(params.num_uavs, jnp.int32),
        detected_enemy_pos=detect_enemy(
            enemy, norm(enemy - uav_pos), draws.detection_noise, params
        ),
        detected_enemy_vel=jnp.zeros((params.num_uavs, 2)),
        enemy_pos=enemy,
        target_pos=target,
        guidance=guidance,
        step_count=jnp.zeros((), jnp.int32),
        episode_index=jnp.asarray(episode_index, jnp.int32),
    ))
