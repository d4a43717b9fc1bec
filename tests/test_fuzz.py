"""Fuzzing `env.step` under `jit`: random valid params, random states, hostile actions.

Each example draws params (hypothesis, within the ranges `validate_params` allows)
and a seed; JAX then draws a batch of `BATCH` states anywhere in and around the
field (any heading, any speed in the bounds, any cooldown and step count) and
`STEPS` steps of actions of which about a third are NaN, +-inf or +-1e30. Every
output must be finite and the model's invariants must hold on every step.
`MAX_EXAMPLES * BATCH * STEPS` = 122,880 fuzzed steps.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uavdef_jax
from uavdef_jax.env.params import EnvParams, zero_kill_distance
from uavdef_jax.env.reward import ENEMY_DESTROYED, RUNNING, TIMEOUT, UAV_CRASHED

BATCH = 512
STEPS = 16
MAX_EXAMPLES = 15
# Static fields (each combination compiles once): swarm size, observation and reward modes.
STATIC = ((1, "paper", "team"), (5, "egocentric", "shooter"), (7, "paper", "shooter"))
HOSTILE = jnp.array([jnp.nan, jnp.inf, -jnp.inf, 1e30, -1e30], jnp.float32)


@st.composite
def valid_params(draw):
    num_uavs, observation_mode, reward_mode = draw(st.sampled_from(STATIC))
    def number(low, high):  # float32 values, as the env holds them (1e-177 would be 0)
        return st.floats(low, high, allow_nan=False, allow_infinity=False).map(
            lambda value: float(np.float32(value)))

    speed_min = draw(number(0.5, 8.0))
    kill_prob_max = draw(number(0.01, 1.0))
    reach = zero_kill_distance(EnvParams(kill_prob_max=kill_prob_max))  # the allowed radius
    overrides = {
        "observation_mode": observation_mode, "reward_mode": reward_mode,
        "dt": draw(number(0.01, 0.5)),
        "max_steps": draw(st.integers(1, 500)),
        "uav_speed_min": speed_min,
        "uav_speed_max": speed_min + draw(number(0.0, 8.0)),
        "accel_tangential_max": draw(number(0.0, 20.0)),
        "accel_normal_max": draw(number(0.0, 20.0)),
        "enemy_speed": draw(number(3.0, 40.0)),
        "collision_course_prob": draw(number(0.0, 1.0)),
        "hit_radius": draw(number(0.01, 10.0)),
        "detection_noise_ratio": draw(number(0.0, 0.5)),
        "attack_radius": float(reach) * draw(number(0.01, 0.999)),
        "attack_cooldown": draw(st.integers(1, 20)),
        "kill_prob_max": kill_prob_max,
        "kill_reward": draw(number(-1e3, 1e3)),
        "crash_reward": draw(number(-1e3, 1e3)),
        "threat_coef": draw(number(0.0, 100.0)),
        "approach_coef": draw(number(0.0, 10.0)),
    }
    try:
        _, params = uavdef_jax.make(num_uavs, **overrides)
    except ValueError as error:  # the draws above stay in the allowed ranges
        raise AssertionError(f"the strategy drew invalid params: {error}") from None
    return params, draw(st.integers(0, 2**31 - 1))


def _random_states(key, states, params):
    """`states` moved anywhere in [-0.2, 1.2] x field, any heading, any speed in bounds."""
    pos_key, heading_key, speed_key, enemy_key, target_key, count_key, cool_key = (
        jax.random.split(key, 7))
    shape = states.uav_pos.shape[:-1]
    size = params.field_size
    heading = jax.random.uniform(heading_key, shape, minval=-jnp.pi, maxval=jnp.pi)
    speed = jax.random.uniform(speed_key, shape, minval=params.uav_speed_min,
                               maxval=params.uav_speed_max)
    enemy = jax.random.uniform(enemy_key, states.enemy_pos.shape, maxval=size)
    return states.replace(
        uav_pos=jax.random.uniform(pos_key, states.uav_pos.shape, minval=-0.2 * size,
                                   maxval=1.2 * size),
        uav_vel=speed[..., None] * jnp.stack([jnp.cos(heading), jnp.sin(heading)], -1),
        enemy_pos=enemy,
        detected_enemy_pos=jnp.broadcast_to(enemy[:, None], states.detected_enemy_pos.shape),
        target_pos=jax.random.uniform(target_key, states.target_pos.shape, maxval=size),
        step_count=jax.random.randint(count_key, shape[:1], 0, params.max_steps),
        uav_cooldown=jax.random.randint(cool_key, shape, 0, params.attack_cooldown + 1),
    )


def _hostile_actions(key, params, shape):
    """Actions in 3x the bounds, about a third of the entries replaced by HOSTILE values."""
    value_key, mask_key, pick_key = jax.random.split(key, 3)
    bound = jnp.array([params.accel_tangential_max, params.accel_normal_max])
    actions = jax.random.uniform(value_key, (*shape, 2), minval=-3.0, maxval=3.0) * bound
    hostile = HOSTILE[jax.random.randint(pick_key, actions.shape, 0, len(HOSTILE))]
    return jnp.where(jax.random.uniform(mask_key, actions.shape) < 0.3, hostile, actions)


def _step_violations(env, params, states, actions, key):
    """One batched step: the next states and, per invariant, how many envs break it."""
    obs, next_states, reward, terminated, truncated, info = jax.vmap(
        env.step, (0, 0, 0, None))(jax.random.split(key, actions.shape[0]), states, actions,
                                   params)
    floats = [leaf for leaf in jax.tree.leaves((obs, next_states, reward, info))
              if jnp.issubdtype(leaf.dtype, jnp.floating)]
    not_finite = sum(jnp.sum(~jnp.isfinite(leaf)) for leaf in floats)
    speed = jnp.linalg.norm(next_states.uav_vel, axis=-1)
    slack = 1e-3 * params.uav_speed_max
    outcome = info["outcome"]
    done = terminated | truncated
    bad_rows = jnp.sum(jnp.any(~jnp.isfinite(actions), axis=-1), axis=-1)
    violations = {
        "non-finite outputs": not_finite,
        "speed outside its bounds": jnp.sum((speed < params.uav_speed_min - slack)
                                            | (speed > params.uav_speed_max + slack)),
        "outcome code outside 0-4": jnp.sum((outcome < RUNNING) | (outcome > TIMEOUT)),
        "terminated is not outcomes 1-3": jnp.sum(
            terminated != ((outcome >= ENEMY_DESTROYED) & (outcome <= UAV_CRASHED))),
        "truncated is not outcome 4": jnp.sum(truncated != (outcome == TIMEOUT)),
        "invalid_actions is not the non-finite rows": jnp.sum(info["invalid_actions"]
                                                              != bad_rows),
        "step count does not advance or restart": jnp.sum(
            next_states.step_count != jnp.where(done, 0, states.step_count + 1)),
        "episode index does not follow the ends": jnp.sum(
            next_states.episode_index != states.episode_index + done),
        "cooldown outside [0, attack_cooldown]": jnp.sum(
            (next_states.uav_cooldown < 0) | (next_states.uav_cooldown > params.attack_cooldown)),
        "timeout before max_steps": jnp.sum((outcome == TIMEOUT)
                                            & (states.step_count + 1 < params.max_steps)),
    }
    return next_states, violations


@functools.cache
def _fuzz_program(num_uavs: int, observation_mode: str, reward_mode: str):
    """`(params, key) -> violations summed over BATCH envs x STEPS steps`, jitted once per
    combination of static fields (params are traced)."""
    env = uavdef_jax.UAVDefenseEnv()

    @jax.jit
    def fuzz(params, key):
        reset_key, state_key, run_key = jax.random.split(key, 3)
        _, states = jax.vmap(env.reset, (0, None))(jax.random.split(reset_key, BATCH), params)
        states = _random_states(state_key, states, params)

        def body(states, step_key):
            action_key, env_key = jax.random.split(step_key)
            actions = _hostile_actions(action_key, params, (BATCH, num_uavs))
            return _step_violations(env, params, states, actions, env_key)

        _, violations = jax.lax.scan(body, states, jax.random.split(run_key, STEPS))
        return jax.tree.map(jnp.sum, violations)

    return fuzz


@pytest.mark.slow
@settings(max_examples=MAX_EXAMPLES, deadline=None)
@given(valid_params())
def test_fuzzed_steps_stay_finite_and_keep_the_invariants(drawn):
    params, seed = drawn
    fuzz = _fuzz_program(params.num_uavs, params.observation_mode, params.reward_mode)
    violations = {name: int(count) for name, count in
                  fuzz(params, jax.random.key(seed)).items()}
    assert violations == dict.fromkeys(violations, 0), violations


def test_the_hostile_actions_hold_every_hostile_value():
    _, params = uavdef_jax.make(3)
    actions = np.asarray(_hostile_actions(jax.random.key(0), params, (BATCH, 3)))
    assert np.isnan(actions).any() and np.isposinf(actions).any() and np.isneginf(actions).any()
    assert (actions == 1e30).any() and (actions == -1e30).any()
    assert 0.2 < np.mean(~np.isfinite(actions) | (np.abs(actions) == 1e30)) < 0.4
