"""Public API: shapes, dtypes, spaces, jit/vmap, compile-once, determinism, info."""

from __future__ import annotations

import functools

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.env.draws import sample_step_draws
from uavdef_jax.env.params import validate_params

NUM_ENVS = 8


def test_make_returns_env_and_default_params():
    env, params = uavdef_jax.make()
    assert isinstance(env, uavdef_jax.UAVDefenseEnv)
    assert params.num_uavs == 5 and params.observation_dim == 34
    assert params.attack_radius == 3.0 and params.enemy_speed == 10.5


def test_reset_and_step_shapes_dtypes_and_spaces(env_and_params):
    env, params = env_and_params
    obs, state = env.reset(jax.random.key(0), params)
    obs_space, action_space = env.observation_space(params), env.action_space(params)
    assert obs.shape == obs_space.shape == (5, 34) and obs.dtype == obs_space.dtype
    assert action_space.shape == (5, 2) and action_space.dtype == np.float32
    np.testing.assert_allclose(action_space.high[0], [2.0, 1.0])
    action = action_space.sample(jax.random.key(1))
    assert bool(action_space.contains(action))
    assert not bool(action_space.contains(action * 3.0))
    assert obs_space.contains(obs[:1]).item() is False  # wrong shape
    obs, state, reward, terminated, truncated, info = env.step(
        jax.random.key(2), state, action, params
    )
    assert obs.shape == (5, 34) and obs.dtype == jnp.float32
    assert reward.shape == (5,) and reward.dtype == jnp.float32
    assert terminated.shape == () and terminated.dtype == jnp.bool_
    assert truncated.shape == () and truncated.dtype == jnp.bool_
    expected = {"outcome": (), "guidance": (), "episode_length": (), "episode_index": (),
                "invalid_actions": (), "crashed": (5,), "fired": (5,), "kills": (5,),
                "final_observation": (5, 34)}
    assert {k: v.shape for k, v in info.items()} == expected
    assert state.uav_pos.shape == (5, 2) and state.uav_cooldown.dtype == jnp.int32


def test_vmap_over_envs_and_over_params(env_and_params):
    env, params = env_and_params
    keys = jax.random.split(jax.random.key(0), NUM_ENVS)
    obs, state = jax.jit(jax.vmap(env.reset, (0, None)))(keys, params)
    assert obs.shape == (NUM_ENVS, 5, 34)
    # Domain randomisation: a different attack radius per env, one program.
    radii = jnp.linspace(1.0, 4.0, NUM_ENVS)
    batched_params = params.replace(attack_radius=radii)
    axes = jax.tree.map(lambda _: None, params).replace(attack_radius=0)
    step = jax.jit(jax.vmap(env.step, (0, 0, 0, axes)))
    action = jnp.zeros((NUM_ENVS, 5, 2))
    batched = step(keys, state, action, batched_params)
    for i in (0, NUM_ENVS - 1):
        single = jax.jit(env.step)(keys[i], jax.tree.map(lambda x, i=i: x[i], state), action[i],
                                   params.replace(attack_radius=float(radii[i])))
        chex.assert_trees_all_close(jax.tree.map(lambda x, i=i: x[i], batched), single,
                                    rtol=1e-5, atol=1e-5)
    validate_params(batched_params)  # stacked params are validated element-wise
    with pytest.raises(ValueError, match="attack_radius"):
        validate_params(params.replace(attack_radius=radii.at[3].set(6.0)))


def test_jitted_step_compiles_once_across_values(env_and_params):
    env, params = env_and_params

    @jax.jit
    @chex.assert_max_traces(n=1)
    def step(key, state, action, params):
        return env.step(key, state, action, params)

    _, state = env.reset(jax.random.key(0), params)
    for i in range(3):
        out = step(jax.random.key(i), state, jnp.full((5, 2), 0.1 * i, jnp.float32), params)
        state = out[1]
    # New traced values (not static fields) reuse the compiled program.
    step(jax.random.key(9), state, jnp.zeros((5, 2)), params.replace(attack_radius=2.0, dt=0.05))


def _rollout(env, params, key, num_steps=60):
    def body(carry, step_key):
        obs, state = carry
        key_action, key_step = jax.random.split(step_key)
        action = env.action_space(params).sample(key_action)
        obs, state, reward, terminated, truncated, info = env.step(
            key_step, state, action, params)
        return (obs, state), (obs, reward, info["outcome"])

    reset_key, key = jax.random.split(key)
    init = env.reset(reset_key, params)
    return jax.lax.scan(body, init, jax.random.split(key, num_steps))[1]


def test_same_key_same_trajectory_different_key_different(env_and_params):
    env, params = env_and_params
    rollout = jax.jit(lambda key: _rollout(env, params, key))
    first, again, other = rollout(jax.random.key(3)), rollout(jax.random.key(3)), rollout(
        jax.random.key(4))
    chex.assert_trees_all_equal(first, again)
    assert not np.allclose(np.asarray(first[0]), np.asarray(other[0]))


def test_non_finite_actions_are_zero_acceleration_and_counted(env_and_params):
    env, params = env_and_params
    _, state = env.reset(jax.random.key(0), params)
    draws = sample_step_draws(jax.random.key(1), params)
    clean = jnp.zeros((5, 2))
    dirty = clean.at[0, 0].set(jnp.nan).at[3, 1].set(jnp.inf).at[4, 0].set(-jnp.inf)
    out_clean = env.step_with_draws(state, clean, draws, params)
    out_dirty = env.step_with_draws(state, dirty, draws, params)
    chex.assert_trees_all_equal(out_clean[1], out_dirty[1])
    assert int(out_dirty[5]["invalid_actions"]) == 3
    assert int(out_clean[5]["invalid_actions"]) == 0
    assert np.all(np.isfinite(np.asarray(out_dirty[0])))


def test_actions_beyond_bounds_are_clipped(env_and_params):
    env, params = env_and_params
    _, state = env.reset(jax.random.key(0), params)
    draws = sample_step_draws(jax.random.key(1), params)
    at_bound = jnp.tile(jnp.array([2.0, -1.0]), (5, 1))
    out_bound = env.step_with_draws(state, at_bound, draws, params)
    out_far = env.step_with_draws(state, at_bound * 50.0, draws, params)
    chex.assert_trees_all_equal(out_bound[1], out_far[1])


def test_outcome_timeout_truncates_and_auto_resets():
    env, params = uavdef_jax.make(max_steps=3)
    obs0, state = env.reset(jax.random.key(0), params)
    for i in range(3):
        obs, state, _, terminated, truncated, info = env.step(
            jax.random.key(i), state, jnp.zeros((5, 2)), params)
    assert int(info["outcome"]) == 4 and bool(truncated) and not bool(terminated)
    assert int(info["episode_length"]) == 3 and int(state.step_count) == 0
    assert int(state.episode_index) == 1 and int(info["episode_index"]) == 0
    assert not np.allclose(np.asarray(obs), np.asarray(info["final_observation"]))


def test_egocentric_mode_has_documented_dimension():
    env, params = uavdef_jax.make(observation_mode="egocentric")
    obs, state = env.reset(jax.random.key(0), params)
    assert obs.shape == (5, 34)
    # Own-relative: the target offset equals target - own position.
    np.testing.assert_allclose(
        np.asarray(obs[:, 0:2]) * 100.0,
        np.asarray(state.target_pos - state.uav_pos), rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("num_uavs", [1, 3])
def test_small_swarms_pad_missing_neighbours_with_zeros(num_uavs):
    env, params = uavdef_jax.make(num_uavs=num_uavs)
    obs, _ = jax.jit(env.reset)(jax.random.key(0), params)
    present = num_uavs - 1
    assert np.all(np.asarray(obs[:, 10 + 8 * present:]) == 0.0)
    if present:
        assert np.all(np.any(np.asarray(obs[:, 10:10 + 8 * present]) != 0.0, axis=-1))


def test_env_instances_are_interchangeable_static_arguments(env_and_params):
    _, params = env_and_params

    @functools.partial(jax.jit, static_argnums=0)
    @chex.assert_max_traces(n=1)
    def reset(env, key):
        return env.reset(key, params)

    reset(uavdef_jax.UAVDefenseEnv(), jax.random.key(0))
    reset(uavdef_jax.UAVDefenseEnv(), jax.random.key(1))  # a new instance: no retrace


def test_wrong_action_shape_is_rejected(env_and_params):
    env, params = env_and_params
    _, state = env.reset(jax.random.key(0), params)
    with pytest.raises(ValueError, match=r"expected \(num_uavs, 2\) = \(5, 2\)"):
        env.step(jax.random.key(1), state, jnp.zeros((1, 2)), params)


def test_action_space_works_with_traced_params(env_and_params):
    env, params = env_and_params
    sample = jax.jit(lambda key, p: env.action_space(p).sample(key))
    action = sample(jax.random.key(0), params.replace(accel_tangential_max=0.5))
    assert action.shape == (5, 2) and float(jnp.max(jnp.abs(action[:, 0]))) <= 0.5


def test_state_stays_float32_with_x64_enabled():
    with jax.enable_x64(True):
        env, params = uavdef_jax.make()
        obs, state = jax.jit(env.reset)(jax.random.key(0), params)

        def body(state, key):
            obs, state, reward, *_ = env.step(key, state, jnp.zeros((5, 2), jnp.float32), params)
            return state, (obs, reward)

        state, (obs, reward) = jax.lax.scan(body, state, jax.random.split(jax.random.key(1), 3))
    assert obs.dtype == reward.dtype == jnp.float32
    assert all(leaf.dtype in (jnp.float32, jnp.int32) for leaf in jax.tree.leaves(state))
