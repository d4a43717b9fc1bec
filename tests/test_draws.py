"""Random draws: the words each key impl gives, and every impl driving reset and step."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.env.draws import random_words, sample_step_draws

KEY_IMPLS = ["threefry2x32", "rbg", "unsafe_rbg", "philox2x32"]
NUM_ENVS = 64
NUM_STEPS = 30


def test_threefry_words_are_the_non_partitionable_bits():
    key = jax.random.key(7)
    with jax.threefry_partitionable(False):
        expected = jax.random.bits(key, (55,), jnp.uint32)
    np.testing.assert_array_equal(random_words(key, 55), expected)
    np.testing.assert_array_equal(random_words(jax.random.PRNGKey(7), 55), expected)


@pytest.mark.parametrize("impl", ["rbg", "philox2x32"])
def test_other_impls_give_their_own_bits(impl):
    key = jax.random.key(7, impl=impl)
    np.testing.assert_array_equal(random_words(key, 55), jax.random.bits(key, (55,), jnp.uint32))


def _batched_rollout(env, params):
    """Jitted, vmapped NUM_STEPS-step rollout `key -> (obs, reward, outcome)` per step."""
    high = env.action_space(params).high
    reset = jax.vmap(env.reset, (0, None))
    step = jax.vmap(env.step, (0, 0, 0, None))

    def body(state, step_key):
        keys = jax.random.split(step_key, NUM_ENVS + 1)
        action = jax.random.uniform(keys[0], (NUM_ENVS, *high.shape), minval=-high, maxval=high)
        obs, state, reward, _, _, info = step(keys[1:], state, action, params)
        return state, (obs, reward, info["outcome"])

    @jax.jit
    def rollout(key):
        reset_key, steps_key = jax.random.split(key)
        _, state = reset(jax.random.split(reset_key, NUM_ENVS), params)
        return jax.lax.scan(body, state, jax.random.split(steps_key, NUM_STEPS))[1]

    return rollout


@pytest.mark.parametrize("impl", KEY_IMPLS)
def test_every_key_impl_drives_jitted_vmapped_episodes(impl, env_and_params):
    env, params = env_and_params
    rollout = _batched_rollout(env, params)
    first, again = rollout(jax.random.key(3, impl=impl)), rollout(jax.random.key(3, impl=impl))
    other = rollout(jax.random.key(4, impl=impl))
    chex.assert_trees_all_equal(first, again)
    obs, reward, outcome = first
    assert obs.shape == (NUM_STEPS, NUM_ENVS, 5, 34) and bool(jnp.all(jnp.isfinite(obs)))
    assert not np.allclose(np.asarray(obs), np.asarray(other[0]))
    # Envs of one batch start from different spawns (distinct draws per env).
    assert np.unique(np.asarray(obs[0, :, 0, :2]), axis=0).shape[0] == NUM_ENVS
    assert bool(jnp.all(jnp.isfinite(reward))) and int(jnp.max(outcome)) <= 4


@pytest.mark.parametrize("impl", KEY_IMPLS)
def test_step_consumes_exactly_the_draws_of_its_key(impl, env_and_params):
    env, params = env_and_params
    _, state = env.reset(jax.random.key(0, impl=impl), params)
    key, action = jax.random.key(1, impl=impl), jnp.zeros((5, 2))
    by_key = jax.jit(env.step)(key, state, action, params)
    by_draws = jax.jit(env.step_with_draws)(state, action, sample_step_draws(key, params), params)
    chex.assert_trees_all_equal(by_key, by_draws)


@pytest.mark.parametrize("impl", KEY_IMPLS)
def test_draws_of_a_batch_have_the_model_distributions(impl):
    params = uavdef_jax.make_params(5)
    keys = jax.random.split(jax.random.key(11, impl=impl), 4096)
    draws = jax.jit(jax.vmap(sample_step_draws, (0, None)))(keys, params)
    uniforms = np.concatenate([np.ravel(draws.kill_u), np.ravel(draws.reset.uav_speed_u)])
    normals = np.concatenate([np.ravel(draws.detection_noise),
                              np.ravel(draws.reset.detection_noise)])
    assert uniforms.min() >= 0.0 and uniforms.max() < 1.0
    assert abs(uniforms.mean() - 0.5) < 0.01 and abs(uniforms.var() - 1 / 12) < 0.005
    assert abs(normals.mean()) < 0.02 and abs(normals.std() - 1.0) < 0.02
