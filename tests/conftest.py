"""Shared fixtures: compiled batched env functions are built once per session.

The session has two XLA CPU devices (as train.py gives a 2-core machine), so that
the data-parallel tests can shard; one-device programs still run on one.
"""

from __future__ import annotations

import jax

jax.config.update("jax_num_cpu_devices", 2)

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import uavdef_jax  # noqa: E402

settings.register_profile(
    "ci", max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow]
)
settings.load_profile("ci")


@pytest.fixture(scope="session")
def env_and_params():
    return uavdef_jax.make()


@pytest.fixture(scope="session")
def batched(env_and_params):
    """Jitted vmapped reset/step over envs with params shared (unbatched)."""
    env, _ = env_and_params
    reset = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))
    step = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))
    return reset, step
