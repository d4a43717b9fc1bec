"""What a training cycle records of the episodes that ended in it, and the greedy
episodes played after a chunk, for both learners."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from uavdef_jax.devices import device_mesh
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.reward import OUTCOME_NAMES
from uavdef_jax.evaluation.rollouts import play_first_episodes
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES

NUM_GUIDANCE_LAWS = len(GUIDANCE_NAMES)
NUM_OUTCOMES = len(OUTCOME_NAMES)


def ended_episode_sums(done: jax.Array, episode_return: jax.Array, info: dict):
    """(episodes, return sum, length sum, outcomes [2, 5]) of the episodes that ended in a
    cycle: `done` [E] marks them, `episode_return` [E] holds their team returns (this
    cycle's reward included), `info` is the env step's; outcomes count them by guidance
    law x outcome code."""
    outcome_one_hot = (
        (info["guidance"][:, None, None] == jnp.arange(NUM_GUIDANCE_LAWS)[:, None])
        & (info["outcome"][:, None, None] == jnp.arange(NUM_OUTCOMES))
        & done[:, None, None])
    return (jnp.sum(done, dtype=jnp.int32),
            jnp.sum(jnp.where(done, episode_return, 0.0)),
            jnp.sum(jnp.where(done, info["episode_length"], 0), dtype=jnp.int32),
            jnp.sum(outcome_one_hot, axis=0, dtype=jnp.int32))


def greedy_outcomes(env: UAVDefenseEnv, act: Callable[[jax.Array], jax.Array],
                    env_params: EnvParams, key: jax.Array, num_episodes: int,
                    num_devices: int) -> jax.Array:
    """Outcome codes [num_episodes] of noise-free episodes of `act(obs [E, N, D]) ->
    action [E, N, 2]`, one per slot; split over a sharded run's `num_devices` devices when
    they divide the episodes evenly (the outcomes are those of one device)."""
    split = num_devices > 1 and num_episodes % num_devices == 0
    mesh = device_mesh(num_devices) if split else None
    return play_first_episodes(env, lambda _, obs: act(obs), env_params, key, num_episodes,
                               mesh)[0]
