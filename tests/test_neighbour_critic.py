"""The critic of the neighbours' actions: its inputs, its TD target and its transitions."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uavdef_jax
from uavdef_jax.agents import make_ddpg
from uavdef_jax.config import AgentConfig, config_from_dict
from uavdef_jax.env.sensing import nearest_neighbours
from uavdef_jax.evaluation.run import evaluate_run
from uavdef_jax.replay import Transition
from uavdef_jax.training.neighbours import neighbour_slots, with_neighbour_context
from uavdef_jax.training.runner import run_training
from uavdef_jax.viz.curves import load_metrics

SCALE = (2.0, 1.0)
SLOTS = 3


def _team(num_uavs, seed):
    """(observations [N, 34], true positions [N, 2]) of a fresh episode."""
    env, params = uavdef_jax.make(num_uavs)
    obs, state = jax.jit(env.reset)(jax.random.key(seed), params)
    return obs, state.uav_pos


@pytest.mark.parametrize("num_uavs", [2, 5, 7])
def test_slots_are_found_as_the_env_filled_them(num_uavs):
    obs, positions = _team(num_uavs, seed=num_uavs)
    expected, valid = jax.jit(nearest_neighbours, static_argnums=1)(positions, SLOTS)
    indices, present = jax.jit(neighbour_slots, static_argnums=1)(obs, SLOTS)
    np.testing.assert_array_equal(present, valid)
    np.testing.assert_array_equal(np.where(valid, indices, -1), np.where(valid, expected, -1))


def test_transition_gets_the_neighbours_actions_and_next_observations():
    obs, _ = _team(4, seed=1)
    next_obs, _ = _team(4, seed=2)
    action = jnp.arange(8, dtype=jnp.float32).reshape(4, 2)
    transition = with_neighbour_context(Transition(
        obs=obs, action=action, reward=jnp.zeros(4), next_obs=next_obs,
        discount=jnp.ones(4)), SLOTS)
    indices, _ = neighbour_slots(obs, SLOTS)
    next_indices, _ = neighbour_slots(next_obs, SLOTS)
    for uav in range(4):
        for slot in range(SLOTS):
            np.testing.assert_array_equal(transition.neighbour_action[uav, slot],
                                          action[indices[uav, slot]])
            np.testing.assert_array_equal(transition.next_neighbour_obs[uav, slot],
                                          next_obs[next_indices[uav, slot]])


def test_empty_slots_hold_zeros():
    obs, _ = _team(2, seed=3)  # one neighbour each, two empty slots
    transition = with_neighbour_context(Transition(
        obs=obs, action=jnp.ones((2, 2)), reward=jnp.zeros(2), next_obs=obs,
        discount=jnp.ones(2)), SLOTS)
    np.testing.assert_array_equal(transition.neighbour_action[:, 0], jnp.ones((2, 2)))
    np.testing.assert_array_equal(transition.neighbour_action[:, 1:], 0.0)
    np.testing.assert_array_equal(transition.next_neighbour_obs[0, 0], obs[1])
    np.testing.assert_array_equal(transition.next_neighbour_obs[:, 1:], 0.0)


def _agent(**overrides):
    config = AgentConfig(critic_output="linear", critic_neighbour_actions=True, **overrides)
    agent = make_ddpg(config, SCALE, num_neighbours=SLOTS)
    return agent, agent.init(jax.random.key(0), 34)


def _batch(key, size=16):
    keys = jax.random.split(key, 5)
    next_neighbour_obs = jax.random.normal(keys[3], (size, SLOTS, 34))
    return Transition(
        obs=jax.random.normal(keys[0], (size, 34)),
        action=jax.random.uniform(keys[1], (size, 2), minval=-1, maxval=1) * jnp.array(SCALE),
        reward=jax.random.normal(keys[2], (size,)),
        next_obs=jax.random.normal(keys[4], (size, 34)),
        discount=jnp.full((size,), 0.9),
        neighbour_action=jax.random.uniform(keys[1], (size, SLOTS, 2), minval=-1,
                                            maxval=1) * jnp.array(SCALE),
        next_neighbour_obs=next_neighbour_obs.at[:, 2].set(0.0),  # slot 2 empty
    )


def test_critic_reads_two_more_inputs_per_neighbour_slot():
    _, state = _agent()
    kernel = state.critic_params["params"]["Dense_0"]["kernel"]
    assert kernel.shape == (34 + 2 + 2 * SLOTS, 100)


def test_q_depends_on_the_neighbours_actions_in_normalised_units():
    agent, state = _agent()
    params = jax.tree.map(lambda p: 30 * p, state.critic_params)
    batch = _batch(jax.random.key(1))
    q = agent.q_value(params, batch.obs, batch.action, batch.neighbour_action)
    moved = agent.q_value(params, batch.obs, batch.action, -batch.neighbour_action)
    assert not np.allclose(q, moved)
    by_hand = agent.critic.apply(params, batch.obs, batch.action / jnp.array(SCALE),
                                 batch.neighbour_action / jnp.array(SCALE))
    np.testing.assert_allclose(q, by_hand, rtol=1e-6)
    with pytest.raises(ValueError, match="neighbour actions"):
        agent.q_value(params, batch.obs, batch.action)


def test_td_target_uses_the_target_actor_at_the_neighbours_next_observations():
    agent, state = _agent()
    batch = _batch(jax.random.key(2))
    next_action = agent.act(state.target_actor_params, batch.next_obs)
    neighbour_next = agent.act(state.target_actor_params, batch.next_neighbour_obs)
    neighbour_next = neighbour_next.at[:, 2].set(0.0)  # the empty slot reads no action
    next_q = agent.q_value(state.target_critic_params, batch.next_obs, next_action,
                           neighbour_next)
    expected = batch.reward + batch.discount * next_q
    q = agent.q_value(state.critic_params, batch.obs, batch.action, batch.neighbour_action)
    np.testing.assert_allclose(jax.jit(agent.td_errors)(state, batch), expected - q, rtol=1e-5,
                               atol=1e-6)
    _, td, _ = jax.jit(agent.update)(state, batch, jnp.ones(16))
    np.testing.assert_allclose(td, expected - q, rtol=1e-5, atol=1e-6)


def test_actor_loss_reads_the_stored_neighbour_actions():
    agent, state = _agent()
    batch = _batch(jax.random.key(3))
    action = agent.act(state.actor_params, batch.obs)
    expected = -jnp.mean(agent.q_value(state.critic_params, batch.obs, action,
                                       batch.neighbour_action))
    loss = agent.actor_loss(state.actor_params, state.critic_params, batch.obs,
                            batch.neighbour_action)
    assert float(loss) == pytest.approx(float(expected), rel=1e-6)


def test_an_observation_without_neighbour_slots_is_refused():
    with pytest.raises(ValueError, match="num_neighbours"):
        make_ddpg(AgentConfig(critic_neighbour_actions=True), SCALE, num_neighbours=0)


def test_trainer_stores_the_neighbour_context_of_every_transition(tmp_path):
    config = config_from_dict({
        "agent": {"actor_hidden": [16], "critic_hidden": [16], "n_step": 3,
                  "critic_neighbour_actions": True, "twin_critics": True,
                  "target_noise_sigma": 0.2},
        "replay": {"kind": "uniform", "staging": False, "capacity": 2048, "batch_size": 32},
        "train": {"num_envs": 4, "total_env_steps": 4 * 40, "warmup_env_steps": 4 * 5,
                  "replay_ratio": 1.6, "num_chunks": 2, "greedy_eval_episodes": 16},
    })
    result = run_training(config, tmp_path / "run", progress=False)
    state, metrics = result.state, load_metrics(tmp_path / "run" / "metrics.csv")
    stored = state.replay.experience
    size = int(state.replay.size)
    assert size == 40 * 4 * 5 and metrics["updates"][-1] > 0
    assert stored.neighbour_action.shape[1:] == (SLOTS, 2)
    assert stored.next_neighbour_obs.shape[1:] == (SLOTS, 34)
    team = jax.tree.map(lambda x: x[:size].reshape((-1, 5) + x.shape[1:]), stored)
    expected = jax.vmap(with_neighbour_context, (0, None))(
        team._replace(neighbour_action=None, next_neighbour_obs=None), SLOTS)
    np.testing.assert_array_equal(team.neighbour_action, expected.neighbour_action)
    np.testing.assert_array_equal(team.next_neighbour_obs, expected.next_neighbour_obs)
    assert np.isfinite(metrics["critic_loss"][-1])  # NaN only in chunks without updates
    # Its policy evaluates like any other (the critic's inputs play no part).
    summary = evaluate_run(tmp_path / "run", episodes=16, figures=False, baselines=[])
    assert summary["learned"]["episodes"] == 16
