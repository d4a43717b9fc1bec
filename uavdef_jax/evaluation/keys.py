"""The PRNG keys of evaluation episodes."""

from __future__ import annotations

import jax


def evaluation_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """(key of the evaluation episodes, key of the recorded episode) of evaluation seed `seed`."""
    key_eval, key_plot = jax.random.split(jax.random.key(seed))
    return key_eval, key_plot
