"""Shared fixtures: compiled batched env functions are built once per session.

The session has two XLA CPU devices (as train.py gives a 2-core machine), so that
the data-parallel tests can shard; one-device programs still run on one.

Most of the suite's time is XLA compiling, and many tests compile the same
program (a tiny run and its resume, `train.py` in a subprocess, fixtures of
several modules). The run therefore shares one JAX persistent compilation
cache between its workers and their subprocesses: a directory made fresh for
each pytest run (`JAX_COMPILATION_CACHE_DIR`, set before the workers start)
and removed at its end, so no run reuses another's compiles.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import jax

jax.config.update("jax_num_cpu_devices", 2)

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

import uavdef_jax  # noqa: E402

CACHE_VARIABLE = "JAX_COMPILATION_CACHE_DIR"


def pytest_configure(config):
    """The controller (or a run without workers) makes the run's compilation cache; the
    workers inherit its variable, and every process points JAX at it."""
    if not hasattr(config, "workerinput") and CACHE_VARIABLE not in os.environ:
        config.uavdef_cache_dir = tempfile.mkdtemp(prefix="uavdef-jax-test-compiles-")
        os.environ[CACHE_VARIABLE] = config.uavdef_cache_dir
    if CACHE_VARIABLE in os.environ:
        jax.config.update("jax_compilation_cache_dir", os.environ[CACHE_VARIABLE])


def pytest_unconfigure(config):
    cache_dir = getattr(config, "uavdef_cache_dir", None)
    if cache_dir is not None:
        shutil.rmtree(cache_dir, ignore_errors=True)
        del os.environ[CACHE_VARIABLE]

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


@pytest.fixture
def rollout_traces(monkeypatch):
    """A list that grows by one each time the evaluation rollout (`run_episodes`) is traced."""
    from uavdef_jax.evaluation import rollouts

    traces = []
    traced = rollouts.play_first_episodes

    def counting(*args, **kwargs):
        traces.append(1)
        return traced(*args, **kwargs)

    monkeypatch.setattr(rollouts, "play_first_episodes", counting)
    return traces
