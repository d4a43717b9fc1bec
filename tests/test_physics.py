"""Direct checks of the physics against hand-computed values (no reference involved)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.env import combat, dynamics, reward
from uavdef_jax.env.draws import sample_step_draws
from uavdef_jax.env.params import zero_kill_distance


class _JittedEnv:
    """The env's functions, jitted: dispatched op by op they take seconds per scene shape."""

    def __init__(self, env):
        self.reset = jax.jit(env.reset)
        self.observe = jax.jit(env.observe)
        self.step_with_draws = jax.jit(env.step_with_draws)
        self.step_without_reset = jax.jit(env.step_without_reset)


ENV = _JittedEnv(uavdef_jax.UAVDefenseEnv())


def _scene(params, uav_pos, uav_vel, enemy_pos, target_pos, guidance=0):
    env = ENV
    _, state = env.reset(jax.random.key(0), params)
    state = state.replace(
        uav_pos=jnp.asarray(uav_pos, jnp.float32), uav_vel=jnp.asarray(uav_vel, jnp.float32),
        enemy_pos=jnp.asarray(enemy_pos, jnp.float32),
        target_pos=jnp.asarray(target_pos, jnp.float32), guidance=jnp.int32(guidance))
    draws = sample_step_draws(jax.random.key(1), params)
    return env, state, draws


def test_pure_pursuit_flies_at_the_target_at_enemy_speed():
    _, params = uavdef_jax.make()
    velocity = dynamics.enemy_velocity(jnp.array([80.0, 80.0]), jnp.array([20.0, 20.0]),
                                       jnp.int32(dynamics.PURE_PURSUIT), params)
    np.testing.assert_allclose(velocity, 10.5 * np.array([-1.0, -1.0]) / np.sqrt(2), rtol=1e-6)


def test_collision_course_keeps_a_constant_heading_and_meets_the_target():
    _, params = uavdef_jax.make()
    enemy, target = jnp.array([85.0, 80.0]), jnp.array([25.0, 15.0])
    headings, hit = [], False
    for _ in range(200):
        velocity = dynamics.enemy_velocity(enemy, target, jnp.int32(1), params)
        headings.append(np.asarray(velocity) / 10.5)
        new_enemy, new_target = dynamics.move_enemy_and_target(enemy, target, jnp.int32(1),
                                                               params)
        if combat.swept_impact(enemy, target, new_enemy, new_target, params.hit_radius):
            hit = True
            break
        enemy, target = new_enemy, new_target
    assert hit
    np.testing.assert_allclose(np.std(headings[:-2], axis=0), 0.0, atol=1e-4)
    # It leads the target: it does not point at the target's current position.
    line_of_sight = (np.array([25.0, 15.0]) - np.array([85.0, 80.0])) / np.hypot(60.0, 65.0)
    assert np.dot(headings[0], line_of_sight) < 0.999


def test_kill_probability_matches_equation_10_in_scaled_units():
    _, params = uavdef_jax.make()
    assert float(combat.kill_probability(jnp.float32(0.0), params)) == pytest.approx(0.85)
    assert float(combat.kill_probability(jnp.float32(3.0), params)) == pytest.approx(
        0.85 - 3.777 * 0.09, abs=1e-6)
    edge = zero_kill_distance(params)
    assert float(combat.kill_probability(jnp.float32(edge), params)) == pytest.approx(0, abs=1e-6)
    assert float(combat.kill_probability(jnp.float32(edge + 1.0), params)) == 0.0


def test_a_uav_in_range_fires_exactly_every_attack_cooldown_cycles():
    _, params = uavdef_jax.make(num_uavs=1)
    cooldown, fired_log = jnp.zeros(1, jnp.int32), []
    for _ in range(7):
        fired, kills, cooldown = combat.resolve_attacks(
            jnp.array([1.0]), jnp.array([False]), cooldown, jnp.array([1.0]), params)
        fired_log.append(bool(fired[0]))
        assert not bool(kills[0])  # kill_u = 1 never kills
    assert fired_log == [True, False, False, True, False, False, True]


def test_out_of_range_or_crashed_uavs_do_not_fire():
    _, params = uavdef_jax.make(num_uavs=3)
    fired, _, _ = combat.resolve_attacks(
        jnp.array([2.9, 3.0, 1.0]), jnp.array([False, False, True]), jnp.zeros(3, jnp.int32),
        jnp.zeros(3), params)
    assert np.asarray(fired).tolist() == [True, False, False]


def test_swept_impact_catches_a_pass_through_a_point_test_would_miss():
    target = jnp.array([50.0, 50.0])
    before, after = jnp.array([48.0, 50.5]), jnp.array([52.0, 50.5])  # both ends 2 away
    assert bool(combat.swept_impact(before, target, after, target, 1.0))
    assert not bool(combat.swept_impact(before + jnp.array([0.0, 1.0]), target,
                                        after + jnp.array([0.0, 1.0]), target, 1.0))


def test_outcome_precedence():
    _, params = uavdef_jax.make()
    code = lambda *flags: int(reward.outcome_code(*map(jnp.bool_, flags), jnp.int32(400),  # noqa: E731
                                                  params))
    assert code(True, True, True) == reward.ENEMY_DESTROYED
    assert code(False, True, True) == reward.TARGET_DESTROYED
    assert code(False, False, True) == reward.UAV_CRASHED
    assert code(False, False, False) == reward.TIMEOUT


def test_kill_on_the_impact_step_is_a_success():
    _, params = uavdef_jax.make(num_uavs=1)
    # Enemy 1.5 from the target, heading at it; the UAV sits on the enemy's next position.
    env, state, draws = _scene(params, [[48.95, 50.0]], [[3.0, 0.0]], [50.0 - 1.5, 50.0],
                               [50.0, 50.0])
    *_, missed = env.step_with_draws(state, jnp.zeros((1, 2)), draws._replace(
        kill_u=jnp.ones(1)), params)
    assert bool(missed["fired"][0]) and int(missed["outcome"]) == reward.TARGET_DESTROYED
    *_, info = env.step_with_draws(state, jnp.zeros((1, 2)), draws._replace(
        kill_u=jnp.zeros(1)), params)
    assert int(info["outcome"]) == reward.ENEMY_DESTROYED


@pytest.mark.parametrize("reward_mode", ["team", "shooter"])
def test_kill_and_crash_on_one_step_rewards(reward_mode):
    _, params = uavdef_jax.make(num_uavs=3, reward_mode=reward_mode)
    uav_pos = [[0.2, 50.0], [70.0, 70.0], [40.0, 30.0]]  # UAV 0 leaves the field
    uav_vel = [[-7.0, 0.0], [3.0, 0.0], [3.0, 0.0]]
    env, state, draws = _scene(params, uav_pos, uav_vel, [70.0, 70.0], [20.0, 20.0])
    draws = draws._replace(kill_u=jnp.zeros(3))
    _, _, rewards, terminated, _, info = env.step_with_draws(state, jnp.zeros((3, 2)), draws,
                                                             params)
    assert int(info["outcome"]) == reward.ENEMY_DESTROYED and bool(terminated)
    assert np.asarray(info["crashed"]).tolist() == [True, False, False]
    assert np.asarray(info["kills"]).tolist() == [False, True, False]
    expected = [-10.0, 100.0, 100.0] if reward_mode == "team" else [-10.0, 100.0, 0.0]
    np.testing.assert_array_equal(np.asarray(rewards), expected)


@pytest.mark.parametrize(("approach_coef", "threat_coef"), [(1.0, 20.0), (0.0, 2.0), (0.5, 20.0)])
def test_shaping_reward_by_hand(approach_coef, threat_coef):
    _, params = uavdef_jax.make(num_uavs=1, approach_coef=approach_coef, threat_coef=threat_coef)
    env, state, draws = _scene(params, [[40.0, 40.0]], [[3.0, 4.0]], [70.0, 80.0], [20.0, 20.0])
    _, stepped, rewards, *_ = env.step_without_reset(state, jnp.zeros((1, 2)), draws, params)
    uav0, uav1 = np.array([40.0, 40.0]), np.asarray(stepped.uav_pos[0])
    enemy0, enemy1 = np.array([70.0, 80.0]), np.asarray(stepped.enemy_pos)
    target1 = np.asarray(stepped.target_pos)
    d0, d1 = np.linalg.norm(enemy0 - uav0), np.linalg.norm(enemy1 - uav1)
    approach = np.dot([3.0, 4.0], (enemy0 - uav0) / d0)
    expected = (approach_coef * ((d0 - d1) + approach)
                - threat_coef / np.linalg.norm(enemy1 - target1))
    assert float(rewards[0]) == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_step_without_reset_keeps_the_finished_episode():
    _, params = uavdef_jax.make(max_steps=1)
    env = ENV
    _, state = env.reset(jax.random.key(0), params)
    draws = sample_step_draws(jax.random.key(1), params)
    obs, stepped, _, _, truncated, info = env.step_without_reset(
        state, jnp.zeros((5, 2)), draws, params)
    assert bool(truncated) and int(stepped.step_count) == 1
    np.testing.assert_allclose(np.asarray(obs), np.asarray(env.observe(stepped, params)),
                               rtol=1e-6, atol=1e-6)  # two programs: fused differently
    assert "final_observation" not in info


def test_speed_is_clamped_keeping_the_direction():
    _, params = uavdef_jax.make(num_uavs=2)
    pos = jnp.zeros((2, 2))
    vel = jnp.array([[7.0, 0.0], [0.0, 3.0]])
    accel = jnp.array([[2.0, 0.0], [-2.0, 0.0]])  # faster than 7, slower than 3
    _, new_vel = dynamics.move_uavs(pos, vel, accel, params)
    np.testing.assert_allclose(np.asarray(new_vel), [[7.0, 0.0], [0.0, 3.0]], atol=1e-6)
    _, turned = dynamics.move_uavs(pos, vel, jnp.array([[0.0, 1.0], [0.0, -1.0]]), params)
    speeds = np.linalg.norm(np.asarray(turned), axis=-1)
    np.testing.assert_allclose(speeds, [7.0, np.sqrt(9.01)], rtol=1e-6)  # only 7.0 clamped
    assert float(turned[0, 1]) > 0 and float(turned[1, 0]) > 0  # +a_perp turns left
