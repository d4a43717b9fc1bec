"""PettingZoo adapter: PettingZoo's own API and seed tests, the native env's numbers,
rendering, and errors naming the problem."""

from __future__ import annotations

import functools
import warnings

import chex
import gymnasium
import jax
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

import uavdef_jax
from uavdef_jax.adapters.pettingzoo import UAVDefenseParallelEnv

NUM_UAVS = 3

# Equal up to float rounding: a jitted program may fuse what eager code does not.
close = functools.partial(chex.assert_trees_all_close, rtol=1e-5, atol=1e-5)
SHORT = {"num_uavs": NUM_UAVS, "max_steps": 20}  # every episode ends within 20 steps


def test_passes_pettingzoo_parallel_api_test_without_warnings():
    env = UAVDefenseParallelEnv(**SHORT)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(env, num_cycles=30)
    assert [str(w.message) for w in caught] == []
    assert env.agents == []  # the episode ended within num_cycles and emptied `agents`


def test_passes_pettingzoo_parallel_seed_test_and_reset_seed_replays():
    parallel_seed_test(lambda: UAVDefenseParallelEnv(**SHORT), num_cycles=20)
    env = UAVDefenseParallelEnv(**SHORT)
    first, _ = env.reset(seed=3)
    again, _ = env.reset(seed=3)
    other, _ = env.reset(seed=4)
    assert all(np.array_equal(first[a], again[a]) for a in env.possible_agents)
    assert not np.array_equal(first["uav_0"], other["uav_0"])
    for seed in (2**32, -1, True):  # 2**32 would replay seed 0's episodes
        with pytest.raises(ValueError, match=r"seed=.* is invalid: expected an integer in"):
            env.reset(seed=seed)


def test_matches_the_native_env_step_for_step():
    """reset(seed=s) splits jax.random.key(s) into (chain, reset key); each step splits the
    chain again; with the same keys the native env gives the same numbers."""
    env = UAVDefenseParallelEnv(num_uavs=NUM_UAVS)
    native, params = uavdef_jax.make(NUM_UAVS)
    observations, infos = env.reset(seed=11)
    assert infos == {a: {} for a in env.possible_agents}
    key, reset_key = jax.random.split(jax.random.key(11))
    native_obs, state = jax.jit(native.reset)(reset_key, params)
    close(np.stack(list(observations.values())), native_obs)
    assert all(o.dtype == np.float32 and o.shape == (34,) for o in observations.values())
    action = np.array([[2.0, 1.0], [0.0, 0.0], [-1.0, 0.5]], np.float32)
    native_step = jax.jit(native.step)
    for _ in range(3):
        observations, rewards, terminations, truncations, infos = env.step(
            {agent: list(row) for agent, row in zip(env.agents, action, strict=True)})
        key, step_key = jax.random.split(key)
        native_obs, state, reward, terminated, truncated, info = native_step(
            step_key, state, action, params)
        close(np.stack(list(observations.values())), native_obs)
        close(np.array(list(rewards.values())), reward)
        assert set(terminations.values()) == {bool(terminated)}
        assert set(truncations.values()) == {bool(truncated)}
        assert infos["uav_2"]["fired"] == bool(info["fired"][2])
        assert infos["uav_0"]["outcome"] == int(info["outcome"])
    assert isinstance(rewards["uav_0"], float)
    assert env.action_space("uav_0") is env.action_space("uav_0")
    assert env.action_space("uav_0") is not env.action_space("uav_1")
    assert isinstance(env.observation_space("uav_1"), gymnasium.spaces.Box)


def test_episode_end_empties_agents_and_step_then_needs_reset():
    env = UAVDefenseParallelEnv(num_uavs=NUM_UAVS, max_steps=2)
    with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
        env.step({})
    env.reset(seed=0)
    zero = {agent: np.zeros(2, np.float32) for agent in env.possible_agents}
    _, _, terminations, truncations, infos = env.step(zero)
    assert env.agents == env.possible_agents and not any(truncations.values())
    _, _, terminations, truncations, infos = env.step(zero)
    assert env.agents == [] and all(truncations.values()) and not any(terminations.values())
    assert infos["uav_1"]["outcome"] == uavdef_jax.TIMEOUT
    with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
        env.step(zero)


def test_render_draws_the_field_as_rgb():
    env = UAVDefenseParallelEnv(num_uavs=NUM_UAVS, render_mode="rgb_array")
    env.reset(seed=0)
    start = env.render()
    for _ in range(15):
        env.step({agent: np.array([2.0, 1.0], np.float32) for agent in env.agents})
    frame = env.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8
    assert len(np.unique(frame.reshape(-1, 3), axis=0)) > 10  # more than a blank canvas
    assert not np.array_equal(frame, start)  # the UAVs, enemy and target moved
    env.close()
    quiet = UAVDefenseParallelEnv(num_uavs=NUM_UAVS)
    quiet.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert quiet.render() is None


@pytest.mark.parametrize(("actions", "error", "message"), [
    ({"uav_0": [0.0, 0.0], "uav_1": [0.0, 0.0]}, ValueError, r"missing agent\(s\) \['uav_2'\]"),
    ({"uav_0": [0, 0], "uav_1": [0, 0], "uav_2": [0, 0], "uav_3": [0, 0]}, ValueError,
     r"unknown agent name\(s\) \['uav_3'\]"),
    ({"uav_0": [0.0], "uav_1": [0.0, 0.0], "uav_2": [0.0, 0.0]}, ValueError,
     r"the action of uav_0 has shape \(1,\)"),
    ([[0.0, 0.0]] * NUM_UAVS, TypeError, "actions must be a dict"),
])
def test_bad_actions_are_errors_naming_the_problem(actions, error, message):
    env = UAVDefenseParallelEnv(num_uavs=NUM_UAVS)
    env.reset(seed=0)
    with pytest.raises(error, match=message):
        env.step(actions)
    assert env.agents == env.possible_agents  # nothing was stepped


def test_bad_construction_and_unknown_agent_are_errors():
    with pytest.raises(ValueError, match="num_uavs"):
        UAVDefenseParallelEnv(num_uavs=0)
    with pytest.raises(ValueError, match="render_mode='human' is invalid"):
        UAVDefenseParallelEnv(num_uavs=NUM_UAVS, render_mode="human")
    with pytest.raises(ValueError, match="unknown agent 'uav_7'"):
        UAVDefenseParallelEnv(num_uavs=NUM_UAVS).action_space("uav_7")
