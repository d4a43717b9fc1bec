"""The JAX env against the independent NumPy reference, on the same random draws."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.env.draws import sample_reset_draws, sample_step_draws
from uavdef_jax.env.generator import initial_state
from uavdef_jax.reference import NumpyReferenceEnv, RefState

TOL = 1e-5  # in normalised units: positions / field_size, velocities / enemy_speed


def _normalisers(params):
    length, speed = params.field_size, params.enemy_speed
    return {
        "uav_pos": length, "uav_vel": speed, "detected_enemy_pos": length,
        "detected_enemy_vel": speed, "enemy_pos": length, "target_pos": length,
    }


def _to_numpy(tree):
    return jax.tree.map(np.asarray, tree)


def _ref_state(state) -> RefState:
    return RefState(**{f.name: np.asarray(getattr(state, f.name))
                       for f in dataclasses.fields(state)})


def _assert_states_close(jax_state, ref_state: RefState, params, where: str):
    scales = _normalisers(params)
    for field in ("uav_pos", "uav_vel", "detected_enemy_pos", "detected_enemy_vel",
                  "enemy_pos", "target_pos"):
        np.testing.assert_allclose(
            np.asarray(getattr(jax_state, field)) / scales[field],
            getattr(ref_state, field) / scales[field], rtol=0, atol=TOL,
            err_msg=f"{field} differs {where}",
        )
    for field in ("uav_cooldown", "guidance", "step_count", "episode_index"):
        np.testing.assert_array_equal(
            np.asarray(getattr(jax_state, field)), getattr(ref_state, field),
            err_msg=f"{field} differs {where}",
        )


def _near_tie_rows(uav_pos, num_neighbours, relative=1e-6):
    """[B, N] True for a UAV whose neighbour order a float's last bits decide: two of
    its num_neighbours + 1 nearest other UAVs within `relative` of each other."""
    n = uav_pos.shape[1]
    distance = np.linalg.norm(uav_pos[:, :, None] - uav_pos[:, None], axis=-1)
    distance[:, np.arange(n), np.arange(n)] = np.inf
    nearest = np.sort(distance, axis=-1)[..., :num_neighbours + 1]
    with np.errstate(invalid="ignore"):  # inf - inf where a swarm has fewer UAVs
        return np.any(np.diff(nearest, axis=-1) <= relative * nearest[..., 1:], axis=-1)


def _assert_observations_close(actual, desired, tied, what):
    """Rows [B, N, F] agree within TOL, except rows of near-tied UAVs (`tied` [B, N]);
    returns how many of those differ."""
    actual = np.asarray(actual)
    differs = np.any(np.abs(actual - desired) > TOL, axis=-1)
    np.testing.assert_allclose(actual[~tied], desired[~tied], atol=TOL, err_msg=what)
    return int(np.sum(differs & tied))


def _actions(key, num_envs, num_uavs, step):
    """Random actions beyond the bounds (clipping), hard turns (crashes), some NaN rows."""
    key_uniform, key_nan = jax.random.split(key)
    actions = jax.random.uniform(key_uniform, (num_envs, num_uavs, 2), minval=-1.2, maxval=1.2)
    actions = actions * jnp.array([2.0, 1.0])
    turning = jnp.arange(num_envs) % 4 == 0
    actions = jnp.where(turning[:, None, None], jnp.array([2.0, -1.0]), actions)
    poisoned = jax.random.uniform(key_nan, (num_envs, num_uavs)) < 0.01
    bad_value = jnp.where(step % 2 == 0, jnp.nan, jnp.inf)
    return actions.at[..., 0].set(jnp.where(poisoned, bad_value, actions[..., 0]))


def run_side_by_side(params, num_envs, num_steps, seed=0, key_impl="threefry2x32"):
    """Teacher-forced comparison: each step both sides start from the JAX state.

    The draws come from keys of `key_impl` (any JAX PRNG impl); both sides consume them.

    Thresholded booleans (fired, kills, crashed) must match exactly: float32 vs float64
    differences could flip one only within ~1e-6 of a threshold, which these seeds
    never reach. Neighbour orders must match too, except for a UAV with two neighbours
    at distances within 1e-6 of each other, whose order the last bit of a float decides
    (a handful of rows in the whole comparison; `_assert_observations_close`).

    Returns the outcome codes seen, [num_steps, num_envs].
    """
    env = uavdef_jax.UAVDefenseEnv()
    ref = NumpyReferenceEnv(params)
    reset_draws = jax.jit(jax.vmap(sample_reset_draws, (0, None)))
    step_draws = jax.jit(jax.vmap(sample_step_draws, (0, None)))
    jax_reset = jax.jit(jax.vmap(lambda d, p: initial_state(d, p, jnp.int32(0)), (0, None)))
    jax_step = jax.jit(jax.vmap(env.step_with_draws, (0, 0, 0, None)))
    jax_observe = jax.jit(jax.vmap(env.observe, (0, None)))

    key = jax.random.key(seed, impl=key_impl)
    key, reset_key = jax.random.split(key)
    draws = reset_draws(jax.random.split(reset_key, num_envs), params)
    state = jax_reset(draws, params)
    ref_obs, ref_state = ref.reset(_to_numpy(draws))
    _assert_states_close(state, ref_state, params, "after reset")
    np.testing.assert_allclose(np.asarray(jax_observe(state, params)), ref_obs, atol=TOL)

    outcomes, excused = [], 0
    for t in range(num_steps):
        key, draw_key, action_key = jax.random.split(key, 3)
        draws = step_draws(jax.random.split(draw_key, num_envs), params)
        action = _actions(action_key, num_envs, params.num_uavs, t)
        obs, next_state, reward, terminated, truncated, info = jax_step(
            state, action, draws, params
        )
        r_obs, r_state, r_reward, r_terminated, r_truncated, r_info = ref.step(
            _ref_state(state), np.asarray(action), _to_numpy(draws)
        )
        where = f"at step {t}"
        _assert_states_close(next_state, r_state, params, where)
        tied = _near_tie_rows(r_state.uav_pos, params.num_neighbours)
        excused += _assert_observations_close(obs, r_obs, tied, f"obs {where}")
        reset = np.asarray(terminated | truncated)[:, None]  # their final obs: another state
        excused += _assert_observations_close(info["final_observation"],
                                              r_info["final_observation"], tied & ~reset,
                                              f"final_observation {where}")
        np.testing.assert_allclose(np.asarray(reward) / params.kill_reward,
                                   r_reward / params.kill_reward, atol=TOL,
                                   err_msg=f"reward {where}")
        np.testing.assert_array_equal(np.asarray(terminated), r_terminated)
        np.testing.assert_array_equal(np.asarray(truncated), r_truncated)
        for name in ("outcome", "guidance", "episode_length", "episode_index",
                     "invalid_actions", "crashed", "fired", "kills"):
            np.testing.assert_array_equal(np.asarray(info[name]), r_info[name],
                                          err_msg=f"info[{name!r}] {where}")
        outcomes.append(np.asarray(info["outcome"]))
        state = next_state
    rows = 2 * num_steps * num_envs * params.num_uavs
    assert excused <= max(2, rows // 10_000), f"{excused} of {rows} rows differ at near-ties"
    return np.stack(outcomes)


def test_reference_agrees_over_thousands_of_steps_with_every_outcome():
    _, params = uavdef_jax.make()
    outcomes = run_side_by_side(params, num_envs=128, num_steps=300)
    # The same compiled step with a short horizon produces timeouts too.
    _, short = uavdef_jax.make(max_steps=40)
    outcomes = np.concatenate([outcomes.ravel(), run_side_by_side(short, 128, 90, 1).ravel()])
    counts = np.bincount(outcomes, minlength=5)
    assert np.all(counts > 0), f"outcome counts {counts} miss a code"


@pytest.mark.parametrize(
    "overrides",
    [
        {"num_uavs": 1},
        {"num_uavs": 2, "observation_mode": "egocentric", "approach_coef": 0.0,
         "threat_coef": 2.0, "crash_reward": -100.0},
        {"num_uavs": 30, "observation_mode": "egocentric", "reward_mode": "shooter"},
    ],
    ids=["1uav", "2uav-egocentric-tuned-reward", "30uav-egocentric-shooter"],
)
def test_reference_agrees_for_other_swarms_and_modes(overrides):
    _, params = uavdef_jax.make(**overrides)
    outcomes = run_side_by_side(params, num_envs=32, num_steps=120, seed=2)
    assert {1, 2} <= set(np.unique(outcomes)), "both the kill and the hit branch must run"


def test_reference_agrees_on_the_draws_of_rbg_keys():
    _, params = uavdef_jax.make()
    outcomes = run_side_by_side(params, num_envs=32, num_steps=120, seed=3, key_impl="rbg")
    assert {1, 2} <= set(np.unique(outcomes)), "both the kill and the hit branch must run"
