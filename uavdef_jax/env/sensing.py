"""Noisy detection, nearest-neighbour communication and the observation."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from uavdef_jax.env.geometry import heading
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.state import EnvState

# Swarms up to this size pick neighbours by ranking (fewer, larger fused loops);
# larger ones by repeated minima (less work per UAV).
RANKING_MAX_UAVS = 16

# Outward normals of the boundaries in the order x = 0, y = 0, x = F, y = F.
_BOUNDARY_ANGLES = np.array([np.pi, -np.pi / 2, 0.0, np.pi / 2], np.float32)


def detect_enemy(
    enemy_pos: jax.Array, enemy_distance: jax.Array, noise: jax.Array, params: EnvParams
) -> jax.Array:
    """Noisy enemy positions [N, 2] seen by each UAV.

    Args:
        enemy_pos: [2] true enemy position.
        enemy_distance: [N] true UAV-enemy distances; the noise sigma per axis is
            `detection_noise_ratio * distance`.
        noise: [N, 2] standard normal draws.
    """
    return enemy_pos + params.detection_noise_ratio * enemy_distance[:, None] * noise


def nearest_neighbours(pos: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """Indices of each UAV's k nearest other UAVs, nearest first (ties: lower index).

    Args:
        pos: [N, 2] positions.
        k: number of neighbour slots (static).

    Returns:
        indices [N, k] int32 and valid [N, k] bool (False for the empty slots
        of a swarm with fewer than k + 1 UAVs).
    """
    n = pos.shape[0]
    if k == 0:
        return jnp.zeros((n, 0), jnp.int32), jnp.zeros((n, 0), bool)
    x, y = pos[:, 0], pos[:, 1]
    sq_dist = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
    sq_dist = jnp.where(jnp.eye(n, dtype=bool), jnp.inf, sq_dist)
    if n <= RANKING_MAX_UAVS:
        indices, valid = _nearest_by_ranking(sq_dist, k)
    else:
        indices, valid = _nearest_by_repeated_min(sq_dist, k)
    return indices.astype(jnp.int32), valid


def _nearest_by_ranking(sq_dist: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """k nearest from the rank of every candidate: O(N^3) work in two fused passes."""
    n = sq_dist.shape[0]
    order = jnp.arange(n)
    candidate, rival = sq_dist[:, :, None], sq_dist[:, None, :]
    ahead = (rival < candidate) | ((rival == candidate) & (order[None, None, :] < order[:, None]))
    rank = jnp.sum(ahead, axis=-1)  # [i, j]: UAVs nearer to i than j (ties: lower index)
    chosen = rank[:, None, :] == jnp.arange(k)[None, :, None]  # [i, slot, j]
    indices = jnp.sum(jnp.where(chosen, order, 0), axis=-1)
    valid = jnp.any(chosen & (sq_dist[:, None, :] < jnp.inf), axis=-1)
    return indices, valid


def _nearest_by_repeated_min(sq_dist: jax.Array, k: int) -> tuple[jax.Array, jax.Array]:
    """k nearest by k passes of (min, first index at the min): O(k N^2) work."""
    n = sq_dist.shape[0]
    others = jnp.arange(n)[None, :]
    indices, valid = [], []
    for _ in range(k):
        best = jnp.min(sq_dist, axis=1, keepdims=True)
        nearest = jnp.min(jnp.where(sq_dist == best, others, n - 1), axis=1, keepdims=True)
        indices.append(nearest)
        valid.append(best < jnp.inf)
        sq_dist = jnp.where(others == nearest, jnp.inf, sq_dist)
    return jnp.concatenate(indices, axis=1), jnp.concatenate(valid, axis=1)


def _gather_neighbours(features: jax.Array, indices: jax.Array, valid: jax.Array) -> jax.Array:
    """[N, F] per-UAV features -> [N, k * F] of each UAV's neighbours (zeros if empty)."""
    gathered = jnp.where(valid[..., None], features[indices], 0.0)
    return gathered.reshape(features.shape[0], -1)


def _boundary_distance_and_bearing(
    pos: jax.Array, vel: jax.Array, field_size: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Distance [N] to the nearest boundary and its bearing [N] in [-pi, pi) from the heading."""
    gaps = jnp.concatenate([pos, field_size - pos], axis=-1)  # [N, 4]: x, y, F - x, F - y
    nearest = jnp.argmin(gaps, axis=-1)
    direction = heading(vel)
    own_angle = jnp.arctan2(direction[:, 1], direction[:, 0])
    bearing = jnp.asarray(_BOUNDARY_ANGLES)[nearest] - own_angle
    return jnp.min(gaps, axis=-1), jnp.mod(bearing + jnp.pi, 2 * jnp.pi) - jnp.pi


def observe(state: EnvState, params: EnvParams) -> jax.Array:
    """The observation [N, 10 + 8k] of every UAV (docs/model.md, "Observation")."""
    scale_pos, scale_vel = params.field_size, params.enemy_speed
    indices, valid = nearest_neighbours(state.uav_pos, params.num_neighbours)
    n = state.uav_pos.shape[0]
    if params.observation_mode == "paper":
        target = jnp.broadcast_to(state.target_pos, (n, 2))
        own = jnp.concatenate(
            [
                target / scale_pos,
                state.uav_pos / scale_pos,
                state.uav_vel / scale_vel,
                state.detected_enemy_pos / scale_pos,
                state.detected_enemy_vel / scale_vel,
            ],
            axis=-1,
        )
        obs = jnp.concatenate([own, _gather_neighbours(own[:, 2:], indices, valid)], axis=-1)
        return obs.astype(jnp.float32)

    pos, vel = state.uav_pos, state.uav_vel
    boundary_distance, boundary_bearing = _boundary_distance_and_bearing(
        pos, vel, params.field_size
    )
    own = jnp.concatenate(
        [
            (state.target_pos - pos) / scale_pos,
            vel / scale_vel,
            (state.detected_enemy_pos - pos) / scale_pos,
            state.detected_enemy_vel / scale_vel,
            boundary_distance[:, None] / scale_pos,
            boundary_bearing[:, None] / jnp.pi,
        ],
        axis=-1,
    )
    absolute = jnp.concatenate(
        [pos, vel, state.detected_enemy_pos, state.detected_enemy_vel], axis=-1
    )
    neighbours = absolute[indices] - jnp.concatenate(
        [pos, vel, pos, jnp.zeros_like(vel)], axis=-1
    )[:, None, :]
    scale = jnp.array([scale_pos, scale_pos, scale_vel, scale_vel] * 2)
    neighbours = jnp.where(valid[..., None], neighbours / scale, 0.0).reshape(n, -1)
    return jnp.concatenate([own, neighbours], axis=-1).astype(jnp.float32)
