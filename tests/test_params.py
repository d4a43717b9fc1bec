"""Invalid params are rejected by `make` with a message naming the field."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.env.params import EnvParams, validate_params, zero_kill_distance

BAD_PARAMS = [
    ({"num_uavs": 0}, "num_uavs"),
    ({"num_uavs": 65}, "num_uavs"),
    ({"num_uavs": 2.5}, "num_uavs"),
    ({"dt": 0.0}, "dt"),
    ({"dt": -0.1}, "dt"),
    ({"dt": float("nan")}, "dt"),
    ({"uav_speed_min": 8.0}, "uav_speed_min"),
    ({"attack_radius": 5.0}, "attack_radius"),
    ({"attack_radius": 0.0}, "attack_radius"),
    ({"max_steps": 0}, "max_steps"),
    ({"attack_cooldown": 0}, "attack_cooldown"),
    ({"target_spawn_high": (30.0, 120.0)}, "target_spawn"),
    ({"enemy_spawn_low": (95.0, 70.0)}, "enemy_spawn"),
    ({"enemy_spawn_low": (-5.0, 70.0), "enemy_spawn_high": (10.0, 90.0)}, "enemy_spawn"),
    ({"uav_spawn_gap_max": 30.0}, "uav_spawn_gap_max"),
    ({"uav_spawn_gap_min": 9.0}, "uav_spawn_gap_min"),
    ({"collision_course_prob": 1.5}, "collision_course_prob"),
    ({"kill_prob_max": 0.0}, "kill_prob_max"),
    ({"observation_mode": "pixels"}, "observation_mode"),
    ({"reward_mode": "selfish"}, "reward_mode"),
    ({"target_velocity": (11.0, 0.0)}, "target_velocity"),
    ({"target_velocity": (1.0, 2.0, 3.0)}, "target_velocity"),
    ({"num_neighbours": -1}, "num_neighbours"),
    ({"enemy_speeed": 3.0}, "enemy_speeed"),
    ({"num_uavs": True}, "num_uavs"),
    ({"max_steps": True}, "max_steps"),
    ({"max_steps": 40.0}, "max_steps"),
    ({"num_neighbours": 1_000_000}, "num_neighbours"),
    ({"uav_spawn_gap_max": float("nan")}, "uav_spawn_gap_max"),
    ({"uav_speed_max": float("inf")}, "uav_speed_max"),
    ({"detection_noise_ratio": float("inf")}, "detection_noise_ratio"),
    ({"kill_reward": float("nan")}, "kill_reward"),
    ({"target_velocity": (float("nan"), 0.0)}, "target_velocity"),
    ({"target_velocity": ["a", 1]}, "target_velocity"),
    ({"dt": "fast"}, "dt"),
    ({"dt": True}, r"EnvParams\.dt=True is invalid: allowed a number \(not a boolean\)"),
    ({"kill_reward": 1e39}, r"EnvParams\.kill_reward=1e\+39 is invalid: allowed a finite "
     r"float32 number, \|x\| <= 3\.4e38"),
    ({"threat_coef": 10**400}, r"EnvParams\.threat_coef=<an integer of 401 digits> is invalid"),
    ({"max_steps": 2**20 + 1}, r"EnvParams\.max_steps=1048577 is invalid: allowed an integer "
     r"in \[1, 1048576\]"),
    ({"attack_cooldown": True}, r"EnvParams\.attack_cooldown=True is invalid: allowed an "
     r"integer \(not a boolean\)"),
    ({"observation_mode": 3}, r"EnvParams\.observation_mode=3 is invalid: allowed a string"),
    ({"target_velocity": (True, 0.0)}, r"EnvParams\.target_velocity=\(True, 0\.0\) is invalid: "
     r"allowed a pair of numbers \(x, y\)"),
    ({"target_velocity": "ab"}, r"EnvParams\.target_velocity='ab' is invalid: allowed a pair"),
    ({"enemy_spawn_low": (70.0, 1e39)}, r"EnvParams\.enemy_spawn_low=\(70\.0, 1e\+39\) is "
     r"invalid: allowed a pair of numbers \(x, y\), each a finite float32 number"),
    ({"reward_mode": "x" * 10**5}, r"EnvParams\.reward_mode='x{60,}\.*… is invalid: allowed "
     r"one of"),
]


@pytest.mark.parametrize(("overrides", "field"), BAD_PARAMS,
                         ids=[next(iter(o)) + f"-{i}" for i, (o, _) in enumerate(BAD_PARAMS)])
def test_make_rejects_invalid_params_naming_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        uavdef_jax.make(**overrides)


def test_valid_overrides_are_accepted_and_lists_become_tuples():
    _, params = uavdef_jax.make(num_uavs=64, target_velocity=[1.0, 0.5], attack_radius=4.7)
    assert params.num_uavs == 64 and params.target_velocity == (1.0, 0.5)


def test_numbers_are_converted_to_their_declared_types():
    _, params = uavdef_jax.make(dt="5e-2", attack_radius=2, target_velocity=["1e-1", 0],
                                max_steps=50)
    assert params.dt == 0.05 and isinstance(params.attack_radius, float)
    assert params.target_velocity == (0.1, 0.0) and params.max_steps == 50


@pytest.mark.parametrize(("fields", "message"), [
    ({"dt": True}, "EnvParams.dt=True is invalid: allowed numbers (not booleans or strings)"),
    ({"dt": "0.1"}, "EnvParams.dt='0.1' is invalid: allowed numbers (not booleans or strings)"),
    ({"kill_reward": jnp.array([1.0, jnp.inf])}, "is invalid: allowed finite numbers"),
    ({"crash_reward": np.array([1.0, 1e39])}, "is invalid: allowed finite float32 numbers, "
     "|x| <= 3.4e38"),
    ({"target_velocity": (1.0, 2.0, 3.0)}, "EnvParams.target_velocity=(1.0, 2.0, 3.0) is "
     "invalid: allowed a pair of numbers (x, y)"),
    ({"observation_mode": ["paper"]}, "EnvParams.observation_mode=['paper'] is invalid: "
     "allowed one of ('paper', 'egocentric')"),
    ({"max_steps": jnp.array([400, 2**21])}, "EnvParams.max_steps=Array([    400, 2097152], "
     "dtype=int32) is invalid: allowed an integer in [1, 1048576]"),
])
def test_params_built_directly_are_checked_against_their_types(fields, message):
    with pytest.raises(ValueError) as error:
        validate_params(EnvParams(**fields))
    assert message in str(error.value)


def test_zero_kill_distance_matches_the_model():
    assert zero_kill_distance(EnvParams()) == pytest.approx(4.744, abs=1e-3)
    validate_params(EnvParams(attack_radius=zero_kill_distance(EnvParams())))


def test_error_message_states_the_allowed_range():
    with pytest.raises(ValueError, match=r"allowed an integer in \[1, 64\]"):
        uavdef_jax.make(num_uavs=100)


@pytest.mark.parametrize("num_uavs", [5, 30])
def test_zero_neighbours_works_for_any_swarm(num_uavs):
    env, params = uavdef_jax.make(num_uavs=num_uavs, num_neighbours=0)
    obs, state = jax.jit(env.reset)(jax.random.key(0), params)
    assert obs.shape == (num_uavs, 10)
    obs, *_ = jax.jit(env.step)(jax.random.key(1), state, jnp.zeros((num_uavs, 2)), params)
    assert obs.shape == (num_uavs, 10)


def test_params_as_jax_arrays_are_validated_like_numbers():
    validate_params(EnvParams(dt=jnp.float32(0.1), max_steps=jnp.int32(400)))
    with pytest.raises(ValueError, match="dt"):
        validate_params(EnvParams(dt=jnp.array([0.1, -0.1])))
