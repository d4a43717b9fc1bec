"""Baseline policies: bounded actions, and the ordering random < pursuit < intercept."""

from __future__ import annotations

import jax
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.baselines import POLICIES, decode_observation, get_policy
from uavdef_jax.evaluation import run_episodes, summarize_outcomes, wilson_interval

EPISODES = 512


@pytest.fixture(scope="module")
def success_rates():
    env, params = uavdef_jax.make()
    return {
        name: summarize_outcomes(run_episodes(env, policy, params, jax.random.key(7), EPISODES))
        for name, policy in POLICIES.items()
    }


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_policies_are_jittable_and_within_bounds(name, env_and_params):
    env, params = env_and_params
    obs, _ = env.reset(jax.random.key(0), params)
    action = jax.jit(get_policy(name))(jax.random.key(1), obs, params)
    assert action.shape == (5, 2)
    assert bool(env.action_space(params).contains(action))


def test_heuristics_rank_as_designed(success_rates):
    rate = {name: s["success_rate"] for name, s in success_rates.items()}
    assert rate["random"] < rate["pursuit"] < rate["intercept"], rate
    assert rate["intercept"] > 0.97, rate


def test_summary_counts_add_up(success_rates):
    for summary in success_rates.values():
        assert sum(summary["outcomes"].values()) == EPISODES
        per_law = summary["per_guidance"].values()
        assert sum(s["episodes"] for s in per_law) == EPISODES
        wins = summary["outcomes"]["enemy_destroyed"]
        assert summary["success_rate"] == wins / EPISODES


def test_actions_at_bound_tell_bang_bang_from_interior_control(success_rates):
    at_bound = {name: s["actions_at_bound"] for name, s in success_rates.items()}
    assert at_bound["pursuit"]["a_par"] == 1.0  # full throttle on every cycle
    assert at_bound["intercept"]["a_par"] == 1.0  # full throttle, then full brake
    assert 0.2 < at_bound["intercept"]["a_perp"] < 0.8  # full turns, then fine steering
    # uniform in [-b, b]: P(|a| >= 0.99 b) = 0.01
    assert at_bound["random"]["a_par"] == pytest.approx(0.01, abs=0.003)
    assert at_bound["random"]["a_perp"] == pytest.approx(0.01, abs=0.003)


def test_decode_observation_recovers_physical_units(env_and_params):
    env, params = env_and_params
    obs, state = env.reset(jax.random.key(0), params)
    view = decode_observation(obs, params)
    np.testing.assert_allclose(view.pos, state.uav_pos, rtol=1e-6)
    np.testing.assert_allclose(view.vel, state.uav_vel, rtol=1e-6)


def test_baselines_refuse_the_egocentric_observation():
    env, params = uavdef_jax.make(observation_mode="egocentric")
    obs, _ = env.reset(jax.random.key(0), params)
    with pytest.raises(ValueError, match="paper"):
        get_policy("pursuit")(jax.random.key(0), obs, params)


def test_unknown_policy_is_an_error_listing_the_known_ones():
    with pytest.raises(ValueError, match="intercept"):
        get_policy("teleport")


def test_wilson_interval_known_values():
    low, high = wilson_interval(95, 100)
    assert low == pytest.approx(0.8882, abs=1e-3) and high == pytest.approx(0.9785, abs=1e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)
