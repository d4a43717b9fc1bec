"""The state of one episode (N = num_uavs). Pure data; batch it with `vmap`."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class EnvState:
    """Everything the next step depends on, for ONE episode.

    Positions in field units, velocities in units/s (world frame).
    """

    uav_pos: jax.Array  # [N, 2]
    uav_vel: jax.Array  # [N, 2], speed in [uav_speed_min, uav_speed_max]
    uav_cooldown: jax.Array  # [N] int32, cycles until the UAV may fire again (0: ready)
    detected_enemy_pos: jax.Array  # [N, 2], each UAV's latest noisy detection
    detected_enemy_vel: jax.Array  # [N, 2], finite difference of detections / dt
    enemy_pos: jax.Array  # [2]
    target_pos: jax.Array  # [2]
    guidance: jax.Array  # [] int32, 0 pure pursuit, 1 collision course
    step_count: jax.Array  # [] int32, cycles elapsed in this episode
    episode_index: jax.Array  # [] int32, episodes started in this env slot before this one


def as_float32(state: EnvState) -> EnvState:
    """Cast the float fields to float32 (they stay so even with jax_enable_x64)."""
    return jax.tree.map(
        lambda x: x.astype(jnp.float32) if jnp.issubdtype(x.dtype, jnp.floating) else x, state
    )
