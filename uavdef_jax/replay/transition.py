"""The item a replay buffer stores: one UAV's transition."""

from __future__ import annotations

from typing import NamedTuple

import jax


class Transition(NamedTuple):
    """One UAV's step; fields may carry any leading batch shape."""

    obs: jax.Array  # [..., obs_dim]
    action: jax.Array  # [..., 2] physical units, as executed (after noise and clipping)
    reward: jax.Array  # [...] the discounted sum of the (up to n) rewards to next_obs
    next_obs: jax.Array  # [..., obs_dim] the bootstrap observation (pre-reset at episode ends)
    discount: jax.Array  # [...] float32, gamma^m after m steps; 0 after a termination (1-3)
    # With `critic_neighbour_actions` (else None), in the observation's neighbour-slot order
    # (zeros for an empty slot): the physical actions [..., k, 2] the neighbours of obs took in
    # the same step, and the observations [..., k, obs_dim] of the neighbours of next_obs there.
    neighbour_action: jax.Array | None = None
    next_neighbour_obs: jax.Array | None = None
