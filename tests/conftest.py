"""Shared fixtures: compiled batched env functions are built once per session."""

from __future__ import annotations

import jax
import pytest
from hypothesis import HealthCheck, settings

import uavdef_jax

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
