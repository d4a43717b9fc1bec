"""Input features the networks compute from the "paper" observation.

The paper's observation is absolute: world-frame positions and velocities
(positions / field size, velocities / enemy speed, MODEL.md "Observation").
What decides an interception is relative and seen from the UAV: where the
enemy and the target lie and move with respect to its own position and
heading, the frame in which its actions (a_par along the velocity, a_perp
to its left) act. A ReLU network has to learn those rotations, products of
its inputs, from data; `body_frame_features` gives them to it. The features
are a fixed, parameter-free function of the observation, so a policy still
reads only its own observation and the env's API does not change.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.geometry import dot, heading, norm, rotate_90
from uavdef_jax.env.params import NEIGHBOUR_OBSERVATION_FEATURES, OWN_OBSERVATION_FEATURES

OBSERVATION_FEATURES = ("raw", "body_frame")


def num_neighbour_slots(obs_dim: int) -> int:
    """Neighbour slots k of a "paper" observation of `obs_dim` = 10 + 8k features."""
    slots, remainder = divmod(obs_dim - OWN_OBSERVATION_FEATURES, NEIGHBOUR_OBSERVATION_FEATURES)
    if slots < 0 or remainder:
        raise ValueError(f"a 'paper' observation has 10 + 8k features, got {obs_dim}")
    return slots


def _pair(obs: jax.Array, start: int) -> jax.Array:
    return obs[..., start:start + 2]


def body_frame_features(obs: jax.Array) -> jax.Array:
    """The observation [..., 10 + 8k] followed by its relative, body-frame geometry.

    Each vector is rotated into the UAV's frame: component 0 along its velocity,
    component 1 to its left (+90 degrees). Appended, in observation units:

    - own (12): target - own position, enemy - own position, enemy velocity,
      enemy - target position (2 each, rotated); own speed; the distances
      |enemy - own|, |target - own| and |enemy - target|.
    - per neighbour slot (9): its position - own, its velocity, its detected
      enemy position - own, its detected enemy velocity (2 each, rotated);
      its distance. An empty slot (all zeros, fewer than k other UAVs; a real
      UAV never has zero speed) stays all zeros.

    Returns [..., 10 + 8k + 12 + 9k] (73 for the paper's k = 3).
    """
    slots = num_neighbour_slots(obs.shape[-1])
    target, pos, vel = _pair(obs, 0), _pair(obs, 2), _pair(obs, 4)
    enemy, enemy_vel = _pair(obs, 6), _pair(obs, 8)
    forward = heading(vel)
    left = rotate_90(forward)

    def rotate(vector: jax.Array) -> jax.Array:
        return jnp.stack([dot(vector, forward), dot(vector, left)], axis=-1)

    own = [
        rotate(target - pos), rotate(enemy - pos), rotate(enemy_vel), rotate(enemy - target),
        norm(vel)[..., None], norm(enemy - pos)[..., None], norm(target - pos)[..., None],
        norm(enemy - target)[..., None],
    ]
    neighbours = []
    for slot in range(slots):
        start = OWN_OBSERVATION_FEATURES + NEIGHBOUR_OBSERVATION_FEATURES * slot
        other_pos, other_vel = _pair(obs, start), _pair(obs, start + 2)
        other_enemy, other_enemy_vel = _pair(obs, start + 4), _pair(obs, start + 6)
        present = (norm(other_vel) > 0)[..., None]
        features = jnp.concatenate([
            rotate(other_pos - pos), rotate(other_vel), rotate(other_enemy - pos),
            rotate(other_enemy_vel), norm(other_pos - pos)[..., None],
        ], axis=-1)
        neighbours.append(jnp.where(present, features, 0.0))
    return jnp.concatenate([obs, *own, *neighbours], axis=-1)


def network_input(obs: jax.Array, features: str) -> jax.Array:
    """What a network reads: the observation itself (``raw``) or `body_frame_features`."""
    if features == "body_frame":
        return body_frame_features(obs)
    if features != "raw":
        raise ValueError(f"unknown observation features {features!r}; "
                         f"choose from {list(OBSERVATION_FEATURES)}")
    return obs
