"""Outcome codes and per-UAV rewards (MODEL.md, "Order within a step")."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.geometry import dot, norm, unit
from uavdef_jax.env.params import EnvParams

RUNNING = 0
ENEMY_DESTROYED = 1
TARGET_DESTROYED = 2
UAV_CRASHED = 3
TIMEOUT = 4
OUTCOME_NAMES = ("running", "enemy_destroyed", "target_destroyed", "crash", "timeout")


def outcome_code(
    enemy_destroyed: jax.Array,
    target_destroyed: jax.Array,
    any_crashed: jax.Array,
    step_count: jax.Array,
    params: EnvParams,
) -> jax.Array:
    """Outcome [] int32 by precedence: destroyed > target lost > crash > timeout > running."""
    return jnp.select(
        [enemy_destroyed, target_destroyed, any_crashed, step_count >= params.max_steps],
        [ENEMY_DESTROYED, TARGET_DESTROYED, UAV_CRASHED, TIMEOUT],
        RUNNING,
    ).astype(jnp.int32)


def shaping_reward(
    uav_pos_before: jax.Array,
    uav_vel_before: jax.Array,
    enemy_before: jax.Array,
    enemy_distance_after: jax.Array,
    enemy_target_distance_after: jax.Array,
    params: EnvParams,
) -> jax.Array:
    """Dense reward [N]: `approach_coef ((d - d') + v cos(beta)) - threat_coef / d_ct` (eq. 19-20).

    MODEL.md has approach_coef = 1; smaller values weaken the pull towards
    flying straight at the enemy (an option for tuned configs).
    """
    line_of_sight = enemy_before - uav_pos_before
    closing = norm(line_of_sight) - enemy_distance_after
    approach_speed = dot(uav_vel_before, unit(line_of_sight))
    threat = params.threat_coef / jnp.maximum(enemy_target_distance_after, params.hit_radius)
    return params.approach_coef * (closing + approach_speed) - threat


def uav_rewards(
    outcome: jax.Array,
    crashed: jax.Array,
    kills: jax.Array,
    shaping: jax.Array,
    params: EnvParams,
) -> jax.Array:
    """Reward [N] of each UAV given the step's outcome."""
    if params.reward_mode == "shooter":
        kill_reward = jnp.where(kills, params.kill_reward, 0.0)
    else:
        kill_reward = jnp.full_like(shaping, params.kill_reward)
    reward = jnp.where(
        outcome == ENEMY_DESTROYED,
        kill_reward,
        jnp.where(outcome == TARGET_DESTROYED, params.target_lost_reward, shaping),
    )
    return jnp.where(crashed, params.crash_reward, reward)
