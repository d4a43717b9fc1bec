"""Invariants over a long scanned rollout of many envs with random actions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax

NUM_ENVS, NUM_STEPS = 64, 250


@pytest.fixture(scope="module")
def rollout():
    env, params = uavdef_jax.make()

    def one_step(carry, key):
        obs, state = carry
        key_action, key_step = jax.random.split(key)
        keys = jax.random.split(key_step, NUM_ENVS)
        action = jax.random.uniform(key_action, (NUM_ENVS, 5, 2), minval=-1.0, maxval=1.0)
        # A quarter of the envs turn hard all the time so that crashes happen.
        turning = (jnp.arange(NUM_ENVS) % 4 == 0)[:, None, None]
        action = jnp.where(turning, jnp.array([1.0, -1.0]), action) * jnp.array([2.0, 1.0])
        next_obs, next_state, reward, terminated, truncated, info = jax.vmap(
            env.step, (0, 0, 0, None))(keys, state, action, params)
        record = dict(obs=next_obs, reward=reward, terminated=terminated,
                      truncated=truncated, state=next_state, **info)
        return (next_obs, next_state), record

    @jax.jit
    def run(key):
        reset_key, key = jax.random.split(key)
        init = jax.vmap(env.reset, (0, None))(jax.random.split(reset_key, NUM_ENVS), params)
        return jax.lax.scan(one_step, init, jax.random.split(key, NUM_STEPS))[1]

    return jax.tree.map(np.asarray, run(jax.random.key(0))), params


def test_all_values_finite(rollout):
    record, _ = rollout
    for leaf in jax.tree.leaves(record):
        if np.issubdtype(leaf.dtype, np.floating):
            assert np.all(np.isfinite(leaf))


def test_speeds_stay_in_bounds(rollout):
    record, params = rollout
    speeds = np.linalg.norm(record["state"].uav_vel, axis=-1)
    assert speeds.min() >= params.uav_speed_min - 1e-4
    assert speeds.max() <= params.uav_speed_max + 1e-4
    final_speeds = np.linalg.norm(record["final_observation"][..., 4:6], axis=-1) * 10.5
    assert final_speeds.min() >= 3.0 - 1e-4 and final_speeds.max() <= 7.0 + 1e-4


def test_crashed_means_outside_the_field(rollout):
    record, params = rollout
    final_pos = record["final_observation"][..., 2:4] * params.field_size
    outside = np.any((final_pos < 0.0) | (final_pos > params.field_size), axis=-1)
    assert record["crashed"].any(), "the hard-turning envs should crash"
    np.testing.assert_array_equal(record["crashed"], outside)


def test_outcome_codes_match_terminated_and_truncated(rollout):
    record, _ = rollout
    outcome = record["outcome"]
    np.testing.assert_array_equal(record["terminated"], np.isin(outcome, [1, 2, 3]))
    np.testing.assert_array_equal(record["truncated"], outcome == 4)
    assert not np.any(record["terminated"] & record["truncated"])
    crash_steps = outcome == 3
    assert np.all(record["crashed"][crash_steps].any(axis=-1))
    assert np.all(record["kills"].any(axis=-1) == (outcome == 1))
    assert set(np.unique(outcome)) >= {0, 1, 2, 3}


def test_final_observation_differs_exactly_at_episode_ends(rollout):
    record, _ = rollout
    done = record["terminated"] | record["truncated"]
    differs = np.any(record["final_observation"] != record["obs"], axis=(-1, -2))
    np.testing.assert_array_equal(differs, done)


def test_counters_and_rewards_follow_episode_boundaries(rollout):
    record, params = rollout
    done = record["terminated"] | record["truncated"]
    state = record["state"]
    np.testing.assert_array_equal(state.step_count == 0, done)
    np.testing.assert_array_equal(np.diff(state.episode_index, axis=0), done[1:].astype(int))
    reward, outcome, crashed = record["reward"], record["outcome"], record["crashed"]
    np.testing.assert_array_equal(reward[crashed], params.crash_reward)
    survivors = ~crashed
    np.testing.assert_array_equal(reward[(outcome == 1)[..., None] & survivors], 100.0)
    np.testing.assert_array_equal(reward[(outcome == 2)[..., None] & survivors], -100.0)
    # The guidance law is drawn per episode, about half each.
    assert 0.3 < record["guidance"][done].mean() < 0.7
