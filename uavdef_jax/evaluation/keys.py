"""The PRNG keys of evaluation episodes, a stream of their own.

Training starts from `jax.random.key(seed)` (split into the agent, reset and loop
keys); evaluation first folds `EVALUATION_STREAM` into the seed's key, so an
evaluation with the same seed as a run never replays the run's episodes.
"""

from __future__ import annotations

import jax

from uavdef_jax.checks import check_seed

EVALUATION_STREAM = 0xE7A1  # folded into the evaluation seed's key before any split


def evaluation_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """(key of the evaluation episodes, key of the recorded episode) of evaluation seed `seed`.

    Raises ValueError unless `seed` is an integer in [0, 2**32) (`checks.check_seed`).
    """
    episodes_key, recorded_key = jax.random.split(
        jax.random.fold_in(jax.random.key(check_seed(seed)), EVALUATION_STREAM))
    return episodes_key, recorded_key
