"""gymnax adapter: the native step with a team reward, and gymnax's own wrappers on it."""

from __future__ import annotations

import functools

import chex
import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnax.environments import spaces
from gymnax.wrappers import (
    FlattenObservationWrapper,
    GymnaxToDmEnvWrapper,
    GymnaxToGymWrapper,
    GymnaxToVectorGymWrapper,
    LegacyStepAPIWrapper,
    LogWrapper,
    StickyActionWrapper,
)

import uavdef_jax
from uavdef_jax.adapters.gymnax import GymnaxEnv

NUM_UAVS = 3
NUM_ENVS, HORIZON, NUM_STEPS = 4, 5, 12

# Equal up to float rounding: a jitted program may fuse what eager code does not.
close = functools.partial(chex.assert_trees_all_close, rtol=1e-5, atol=1e-5)


def test_step_is_the_native_step_with_the_mean_reward():
    env = GymnaxEnv(num_uavs=NUM_UAVS, kill_reward=50.0)
    native, params = uavdef_jax.make(NUM_UAVS, kill_reward=50.0)
    assert env.default_params == params
    obs, state = env.reset(jax.random.key(0))  # params=None: the default params
    native_obs, native_state = jax.jit(native.reset)(jax.random.key(0), params)
    close(obs, native_obs)
    action = jnp.array([[2.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    obs, state, reward, terminated, truncated, info = env.step(jax.random.key(1), state,
                                                               action, params)
    n_obs, n_state, n_reward, n_terminated, n_truncated, _ = jax.jit(native.step)(
        jax.random.key(1), native_state, action, params)
    close(obs, n_obs)
    close(state, n_state)
    assert reward.shape == () and reward.dtype == jnp.float32
    close(reward, np.mean(n_reward))
    close(info["uav_rewards"], n_reward)
    assert bool(terminated) == bool(n_terminated) == bool(info["terminated"])
    assert bool(truncated) == bool(n_truncated) == bool(info["truncated"])
    assert info["final_observation"].shape == (NUM_UAVS, 34)
    observation_space, action_space = env.observation_space(params), env.action_space(params)
    assert isinstance(observation_space, spaces.Box) and isinstance(action_space, spaces.Box)
    assert observation_space.shape == (NUM_UAVS, 34) and action_space.shape == (NUM_UAVS, 2)
    np.testing.assert_array_equal(action_space.high, np.tile([2.0, 1.0], (NUM_UAVS, 1)))


def test_log_and_flatten_wrappers_in_a_jitted_vmapped_scan():
    env = LogWrapper(FlattenObservationWrapper(GymnaxEnv(num_uavs=NUM_UAVS, max_steps=HORIZON)))
    params = env.default_params
    assert env.observation_space(params).shape == (NUM_UAVS * 34,)
    action_space = env.action_space(params)

    def env_step(state, key):
        action_key, step_key = jax.random.split(key)
        actions = jax.vmap(action_space.sample)(jax.random.split(action_key, NUM_ENVS))
        obs, state, reward, terminated, truncated, info = jax.vmap(
            env.step, (0, 0, 0, None))(jax.random.split(step_key, NUM_ENVS), state, actions,
                                       params)
        return state, {"obs": obs, "reward": reward, "done": terminated | truncated,
                       "final_obs": info["final_observation"], **{
                           name: info[name] for name in ("returned_episode",
                                                         "returned_episode_returns",
                                                         "returned_episode_lengths",
                                                         "returned_episode_valid")}}

    @jax.jit
    def run(key):
        reset_key, key = jax.random.split(key)
        _, state = jax.vmap(env.reset, (0, None))(jax.random.split(reset_key, NUM_ENVS), params)
        return jax.lax.scan(env_step, state, jax.random.split(key, NUM_STEPS))[1]

    out = jax.tree.map(np.asarray, run(jax.random.key(0)))
    assert out["obs"].shape == out["final_obs"].shape == (NUM_STEPS, NUM_ENVS, NUM_UAVS * 34)
    assert out["reward"].shape == (NUM_STEPS, NUM_ENVS)
    ends = (np.arange(NUM_STEPS) + 1) % HORIZON == 0  # only the timeout ends one this soon
    np.testing.assert_array_equal(out["done"], np.repeat(ends[:, None], NUM_ENVS, 1))
    np.testing.assert_array_equal(out["returned_episode"], out["done"])
    assert not out["returned_episode_valid"][:HORIZON - 1].any()
    assert out["returned_episode_valid"][HORIZON - 1:].all()
    for end in np.flatnonzero(ends):
        episode = out["reward"][end - HORIZON + 1:end + 1].sum(axis=0)
        np.testing.assert_allclose(out["returned_episode_returns"][end], episode, rtol=1e-5)
        assert np.all(out["returned_episode_lengths"][end] == HORIZON)


def test_legacy_step_and_dm_env_wrappers():
    env = GymnaxEnv(num_uavs=NUM_UAVS, max_steps=1)  # every step times out
    action = jnp.zeros((NUM_UAVS, 2))
    obs, state = env.reset(jax.random.key(0))
    _, _, reward, terminated, truncated, _ = env.step(jax.random.key(1), state, action)
    assert not bool(terminated) and bool(truncated)
    legacy = LegacyStepAPIWrapper(env)
    result = legacy.step(jax.random.key(1), state, action)
    assert len(result) == 5 and bool(result[3])  # done = terminated | truncated
    np.testing.assert_allclose(result[2], reward)
    dm_env = GymnaxToDmEnvWrapper(env)
    first = dm_env.reset(jax.random.key(0))
    np.testing.assert_array_equal(first.observation, obs)
    timestep = dm_env.step(jax.random.key(1), first, action)
    assert float(timestep.discount) == 1.0  # a timeout is not a terminal state
    np.testing.assert_allclose(timestep.reward, reward)
    assert not np.array_equal(timestep.final_observation, timestep.observation)  # auto-reset


def test_gymnasium_wrappers():
    env = GymnaxToGymWrapper(GymnaxEnv(num_uavs=NUM_UAVS), seed=0)
    assert isinstance(env.action_space, gymnasium.spaces.Box)
    assert env.action_space.shape == (NUM_UAVS, 2)
    assert env.observation_space.shape == (NUM_UAVS, 34)
    obs, _ = env.reset(seed=3)
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs.shape == (NUM_UAVS, 34) and np.shape(reward) == ()
    assert info["uav_rewards"].shape == (NUM_UAVS,)
    vector = GymnaxToVectorGymWrapper(GymnaxEnv(num_uavs=NUM_UAVS), num_envs=2, seed=0)
    obs, _ = vector.reset(seed=3)
    obs, reward, terminated, truncated, _ = vector.step(vector.action_space.sample())
    assert obs.shape == (2, NUM_UAVS, 34) and reward.shape == (2,)


def test_sticky_action_wrapper_cannot_apply_to_continuous_actions():
    with pytest.raises(ValueError, match="requires a Discrete action space"):
        StickyActionWrapper(GymnaxEnv(num_uavs=NUM_UAVS), sticky_action_prob=0.25)


def test_bad_num_uavs_and_bad_action_shape_are_errors():
    with pytest.raises(ValueError, match="num_uavs"):
        GymnaxEnv(num_uavs=65)
    env = GymnaxEnv(num_uavs=NUM_UAVS)
    _, state = env.reset(jax.random.key(0))
    with pytest.raises(ValueError, match=r"action has shape \(2,\); expected \(num_uavs, 2\)"):
        env.step(jax.random.key(1), state, jnp.zeros(2))
