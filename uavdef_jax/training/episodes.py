"""What a training cycle records of the episodes that ended in it, for both learners."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uavdef_jax.env.reward import OUTCOME_NAMES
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
