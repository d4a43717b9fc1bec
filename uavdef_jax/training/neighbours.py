"""What a critic of the neighbours' actions needs from each stored transition.

A UAV's "paper" observation lists its k nearest other UAVs by their exact
positions (MODEL.md, "Sensing and communication"), so each neighbour slot is
identified by matching that position against the team's own positions. From
one env step of the whole team this finds, for every UAV, the actions its
neighbours took and the next observations of the neighbours listed in its
next observation, both in slot order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.params import NEIGHBOUR_OBSERVATION_FEATURES, OWN_OBSERVATION_FEATURES
from uavdef_jax.replay import Transition

OWN_POSITION = slice(2, 4)  # own x, y in the observation (MODEL.md "Observation")


def neighbour_slots(team_obs: jax.Array, num_slots: int) -> tuple[jax.Array, jax.Array]:
    """Which UAV fills each neighbour slot of each UAV's observation.

    Args:
        team_obs: [N, 10 + 8k] the "paper" observations of one env's N UAVs.
        num_slots: k, the neighbour slots of an observation (static).

    Returns:
        indices [N, k] int32, the UAV whose own position equals the slot's
        (nearest when not exactly equal; never the UAV itself), and present
        [N, k] bool, False for an empty slot (all zeros: a real UAV never has
        zero speed), whose index is meaningless.
    """
    starts = OWN_OBSERVATION_FEATURES + NEIGHBOUR_OBSERVATION_FEATURES * jnp.arange(num_slots)
    slot_position = jnp.stack([team_obs[:, starts], team_obs[:, starts + 1]], axis=-1)
    slot_velocity = jnp.stack([team_obs[:, starts + 2], team_obs[:, starts + 3]], axis=-1)
    own_position = team_obs[:, OWN_POSITION]
    sq_dist = jnp.sum((slot_position[:, :, None, :] - own_position[None, None]) ** 2, axis=-1)
    num_uavs = team_obs.shape[0]
    is_self = jnp.eye(num_uavs, dtype=bool)[:, None, :]
    indices = jnp.argmin(jnp.where(is_self, jnp.inf, sq_dist), axis=-1).astype(jnp.int32)
    present = jnp.any(slot_velocity != 0, axis=-1)
    return indices, present


def _gather_slots(values: jax.Array, indices: jax.Array, present: jax.Array) -> jax.Array:
    """values [N, ...] -> [N, k, ...] of each UAV's neighbour slots, zeros where empty."""
    gathered = values[indices]
    mask = present.reshape(present.shape + (1,) * (gathered.ndim - present.ndim))
    return jnp.where(mask, gathered, 0.0)


def with_neighbour_context(transition: Transition, num_slots: int) -> Transition:
    """`transition` of one env's team (leaves [N, ...]) with its neighbour fields set.

    neighbour_action [N, k, 2]: the actions taken in the same step by the UAVs
    in obs's slots. next_neighbour_obs [N, k, obs_dim]: the next observations
    of the UAVs in next_obs's slots. Every UAV of an env shares the step of
    next_obs (episodes end for the whole team), so both come from the team.
    """
    indices, present = neighbour_slots(transition.obs, num_slots)
    next_indices, next_present = neighbour_slots(transition.next_obs, num_slots)
    return transition._replace(
        neighbour_action=_gather_slots(transition.action, indices, present),
        next_neighbour_obs=_gather_slots(transition.next_obs, next_indices, next_present))
