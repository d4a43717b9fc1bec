"""n-step TD transitions from a sliding window of single env steps.

The fused program keeps, per env slot and UAV, the last n single steps. Each
cycle the oldest of them becomes one n-step transition: the discounted sum of
the rewards up to n steps ahead, and the observation to bootstrap from. The
sum stops at the end of an episode: after a termination nothing is
bootstrapped (discount 0), after a timeout the pre-reset observation is.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from uavdef_jax.replay import Transition


class Step(NamedTuple):
    """One env step of every UAV; leaves [..., num_envs, num_uavs(, dim)]."""

    obs: jax.Array  # [..., obs_dim]
    action: jax.Array  # [..., 2]
    reward: jax.Array  # [...]
    next_obs: jax.Array  # [..., obs_dim], pre-reset at an episode's end
    terminated: jax.Array  # [...] float32, 1 where the episode ended by outcome 1-3
    done: jax.Array  # [...] float32, 1 where the episode ended (terminated or timeout)


def one_step_transition(step: Step, gamma: float) -> Transition:
    """The 1-step transition of `step`: discount gamma, 0 after a termination."""
    return Transition(obs=step.obs, action=step.action, reward=step.reward,
                      next_obs=step.next_obs, discount=gamma * (1.0 - step.terminated))


def n_step_transition(steps: Step, gamma: float) -> Transition:
    """The n-step transition that starts at `steps[0]`, for `steps` [n, ...] oldest first.

    With m the number of steps up to and including the first that ends its
    episode (m = n if none does): reward = sum_{k<m} gamma^k r_k,
    next_obs = next_obs_{m-1}, discount = gamma^m, or 0 if step m-1 terminated.
    """
    n = steps.reward.shape[0]
    not_done = 1.0 - steps.done
    alive = jnp.concatenate([jnp.ones_like(not_done[:1]), jnp.cumprod(not_done[:-1], axis=0)])
    powers = gamma ** jnp.arange(n, dtype=jnp.float32).reshape((n,) + (1,) * (alive.ndim - 1))
    last = jnp.zeros_like(steps.done).at[-1].set(1.0)
    ends = alive * jnp.maximum(steps.done, last)  # one-hot over k: the transition's last step
    return Transition(
        obs=steps.obs[0],
        action=steps.action[0],
        reward=jnp.sum(alive * powers * steps.reward, axis=0),
        next_obs=jnp.sum(ends[..., None] * steps.next_obs, axis=0),
        discount=jnp.sum(ends * powers * gamma * (1.0 - steps.terminated), axis=0),
    )


def push(window: Step, step: Step) -> Step:
    """`window` [n, ...] with the oldest step dropped and `step` appended."""
    return jax.tree.map(lambda w, s: jnp.concatenate([w[1:], s[None]]), window, step)
