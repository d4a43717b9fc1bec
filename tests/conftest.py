"""Shared fixtures: compiled batched env functions are built once per session.

The session has two XLA CPU devices (as train.py gives a 2-core machine), so that
the data-parallel tests can shard; one-device programs still run on one.

Most of the suite's time is XLA compiling, and many tests compile the same
program (a tiny run and its resume, `train.py` in a subprocess, fixtures of
several modules). The run therefore shares one JAX persistent compilation
cache between its workers and their subprocesses: a directory made fresh for
each pytest run (`JAX_COMPILATION_CACHE_DIR`, set before the workers start)
and removed at its end, so no run reuses another's compiles. The finished tiny
runs that tests share (`tiny_runs.shared_run`) live in a second such directory.

Every test process compiles with XLA's LLVM optimisation off and with its older
elemental fusion emitters (`FAST_COMPILE_FLAGS`, added to `XLA_FLAGS` before JAX
starts): the suite's programs are tiny, so compiling is most of their time, and these
flags compile the canonical training chunk in about 2 s instead of 8. Its floats may
differ from the default compile's in the last bits (so a near-tie may break the other
way), and every exact comparison within the suite is between programs compiled the
same way. One test compiles exactly as users do, in a subprocess without these flags
(`default_compile`): test_randomize.py's bit-for-bit match of a zero-width range with the
fixed env.

The slowest modules are handed to the workers first (`SLOW_MODULES`; the
Makefile's `--no-loadscope-reorder` keeps that order), so that no worker is left
with one of them while the other idles at the end.
"""

from __future__ import annotations

import os
import shutil
import tempfile

# Before JAX starts its backend, which reads XLA_FLAGS once.
FAST_COMPILE_FLAGS = "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
if FAST_COMPILE_FLAGS not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {FAST_COMPILE_FLAGS}".strip()

import jax  # noqa: E402

jax.config.update("jax_num_cpu_devices", 2)

import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402
from tiny_runs import SHARED_RUNS_VARIABLE  # noqa: E402

import uavdef_jax  # noqa: E402

CACHE_VARIABLE = "JAX_COMPILATION_CACHE_DIR"
# The run's dirs, made by the controller and inherited by the workers: variable -> prefix.
RUN_DIRS = {CACHE_VARIABLE: "uavdef-jax-test-compiles-",
            SHARED_RUNS_VARIABLE: "uavdef-jax-test-runs-"}
# Modules by their time on one worker (pytest --durations), slowest first, so that the
# last module a worker takes is a short one; the others follow in collection order.
SLOW_MODULES = ("test_benchmarks_smoke.py", "test_faults.py", "test_sharding.py", "test_ppo.py",
                "test_sweep.py", "test_train_cli.py", "test_pbt.py", "test_randomize.py",
                "test_planner.py", "test_agents.py", "test_figures.py", "test_training.py",
                "test_neighbour_critic.py", "test_reference.py", "test_notebook.py",
                "test_draws.py", "test_evaluate.py", "test_adapter_jaxmarl.py", "test_env_api.py",
                "test_replay.py", "test_export.py", "test_fuzz.py", "test_sweep_eval.py",
                "test_adapter_gymnax.py", "test_sensing.py", "test_leaderboard.py",
                "test_physics.py")


def pytest_configure(config):
    """The controller (or a run without workers) makes the run's compilation cache and
    shared-runs dir; the workers inherit their variables, and every process points JAX
    at the cache."""
    if not hasattr(config, "workerinput"):
        config.uavdef_run_dirs = [name for name in RUN_DIRS if name not in os.environ]
        for name in config.uavdef_run_dirs:
            os.environ[name] = tempfile.mkdtemp(prefix=RUN_DIRS[name])
    jax.config.update("jax_compilation_cache_dir", os.environ[CACHE_VARIABLE])


def pytest_unconfigure(config):
    for name in getattr(config, "uavdef_run_dirs", []):
        shutil.rmtree(os.environ.pop(name), ignore_errors=True)


def pytest_collection_modifyitems(config, items):
    """The slow modules first (`SLOW_MODULES` order), the others as collected."""
    rank = {name: index for index, name in enumerate(SLOW_MODULES)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))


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
def default_compile(monkeypatch):
    """Subprocesses started by the test compile with the user's XLA flags, not the suite's."""
    flags = os.environ["XLA_FLAGS"].replace(FAST_COMPILE_FLAGS, "").strip()
    monkeypatch.setenv("XLA_FLAGS", flags)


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
