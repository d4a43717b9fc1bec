"""DDPG pieces against hand-computed values."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.agents import (
    Transition,
    add_exploration_noise,
    make_ddpg,
    make_optimizer,
    noise_sigma,
    soft_update,
    td_target,
    weighted_squared_td,
)
from uavdef_jax.config import AgentConfig

SCALE = (2.0, 1.0)


def test_td_target_bootstraps_through_truncation_not_termination():
    reward = jnp.array([1.0, 1.0, -2.0])
    terminated = jnp.array([0.0, 1.0, 0.0])  # the third is a timeout: not terminated
    next_q = jnp.array([10.0, 10.0, 4.0])
    target = td_target(reward, terminated, next_q, gamma=0.9, reward_scale=0.5)
    np.testing.assert_allclose(target, [0.5 + 9.0, 0.5, -1.0 + 3.6], rtol=1e-6)


def test_weighted_squared_td_by_hand():
    loss, td = weighted_squared_td(jnp.array([1.0, 2.0]), jnp.array([3.0, 1.0]),
                                   jnp.array([0.5, 1.0]))
    np.testing.assert_allclose(td, [2.0, -1.0])
    assert float(loss) == pytest.approx((0.5 * 4.0 + 1.0 * 1.0) / 2)


def test_soft_update_is_the_paper_s_sliding_average():
    target = {"w": jnp.array([1.0, 2.0])}
    online = {"w": jnp.array([3.0, -2.0])}
    mixed = soft_update(target, online, 0.2)
    np.testing.assert_allclose(mixed["w"], [0.2 * 1 + 0.8 * 3, 0.2 * 2 - 0.8 * 2], rtol=1e-6)


def test_noise_schedule_decays_per_episode_to_its_floor():
    episodes = jnp.array([0, 1, 10, 100000])
    sigma = noise_sigma(episodes, 1.5, 0.9995, 0.0)
    np.testing.assert_allclose(sigma[:3], 1.5 * 0.9995 ** np.array([0, 1, 10]), rtol=1e-5)
    assert float(noise_sigma(episodes, 1.5, 0.9, 0.1)[-1]) == pytest.approx(0.1)


def test_exploration_noise_is_clipped_to_the_action_bounds():
    action = jnp.zeros((4096, 5, 2))
    noisy = add_exploration_noise(jax.random.key(0), action, jnp.full((4096, 5), 3.0), SCALE)
    assert float(jnp.max(jnp.abs(noisy[..., 0]))) == pytest.approx(2.0)
    assert float(jnp.max(jnp.abs(noisy[..., 1]))) == pytest.approx(1.0)
    small = add_exploration_noise(jax.random.key(1), action, jnp.full((4096, 5), 0.1), SCALE)
    assert float(jnp.std(small)) == pytest.approx(0.1, rel=0.05)


@pytest.fixture(scope="module")
def paper_agent():
    agent = make_ddpg(AgentConfig(), SCALE)
    return agent, agent.init(jax.random.key(0), 34)


def _layer_shapes(params):
    return [leaf.shape for leaf in jax.tree.leaves(params) if leaf.ndim == 2]


def test_networks_have_the_paper_s_layers(paper_agent):
    _, state = paper_agent
    assert _layer_shapes(state.actor_params) == [
        (34, 100), (100, 100), (100, 300), (300, 100), (100, 10), (10, 2)]
    assert _layer_shapes(state.critic_params) == [
        (36, 100), (100, 300), (300, 100), (100, 10), (10, 1)]


def test_actor_output_is_bounded_for_any_input(paper_agent):
    agent, state = paper_agent
    obs = 1e3 * jax.random.normal(jax.random.key(2), (64, 5, 34))
    action = agent.act(jax.tree.map(lambda p: 100 * p, state.actor_params), obs)
    assert action.shape == (64, 5, 2)
    assert float(jnp.max(jnp.abs(action[..., 0]))) <= 2.0
    assert float(jnp.max(jnp.abs(action[..., 1]))) <= 1.0
    assert float(jnp.max(jnp.abs(action[..., 0]))) > 1.9  # saturates: tanh * bound, not clipped


@pytest.mark.parametrize("output", ["tanh", "linear"])
def test_critic_output_modes(output):
    agent = make_ddpg(AgentConfig(critic_output=output), SCALE)
    params = agent.init(jax.random.key(3), 34).critic_params
    big = jax.tree.map(lambda p: 50 * p, params)
    q = agent.q_value(big, jnp.ones((8, 34)), jnp.ones((8, 2)))
    assert q.shape == (8,)
    if output == "tanh":
        assert float(jnp.max(jnp.abs(q))) <= 1.0
    else:
        assert float(jnp.max(jnp.abs(q))) > 1.0


def _batch(key, size=32):
    k1, k2, k3 = jax.random.split(key, 3)
    return Transition(
        obs=jax.random.normal(k1, (size, 34)),
        action=jnp.clip(jax.random.normal(k2, (size, 2)), -1, 1),
        reward=jax.random.normal(k3, (size,)),
        next_obs=jax.random.normal(k1, (size, 34)) * 0.5,
        terminated=(jnp.arange(size) % 3 == 0).astype(jnp.float32),
    )


def test_update_critic_loss_matches_hand_computation(paper_agent):
    agent, state = paper_agent
    batch, weights = _batch(jax.random.key(4)), jnp.linspace(0.1, 1.0, 32)
    next_q = agent.q_value(state.target_critic_params, batch.next_obs,
                           agent.act(state.target_actor_params, batch.next_obs))
    target = batch.reward + 0.99 * (1 - batch.terminated) * next_q
    q = agent.q_value(state.critic_params, batch.obs, batch.action)
    _, td, metrics = agent.update(state, batch, weights)
    np.testing.assert_allclose(td, target - q, rtol=1e-5, atol=1e-6)
    assert float(metrics.critic_loss) == pytest.approx(float(jnp.mean(weights * (target - q) ** 2)),
                                                       rel=1e-5)
    assert float(metrics.q_mean) == pytest.approx(float(jnp.mean(q)), rel=1e-5, abs=1e-7)


def test_target_networks_move_only_every_update_period():
    config = AgentConfig(target_update_period=3, optimizer="adam", actor_lr=1e-2, critic_lr=1e-2)
    agent = make_ddpg(config, SCALE)
    state = agent.init(jax.random.key(5), 34)
    update = jax.jit(agent.update)
    batch, weights = _batch(jax.random.key(6)), jnp.ones(32)
    initial_target = state.target_critic_params
    for _ in range(2):
        state, _, _ = update(state, batch, weights)
    assert jax.tree.all(jax.tree.map(jnp.array_equal, state.target_critic_params,
                                     initial_target))
    before = state
    state, _, _ = update(state, batch, weights)
    expected = soft_update(before.target_critic_params, state.critic_params, 0.2)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7),
                 state.target_critic_params, expected)
    assert int(state.update_count) == 3


def test_actor_gradient_ascends_q():
    """A few actor steps against a fixed critic raise Q(s, mu(s)); a sign error would lower it."""
    agent = make_ddpg(AgentConfig(critic_output="linear"), SCALE)
    state = agent.init(jax.random.key(7), 34)
    obs = jax.random.normal(jax.random.key(8), (256, 34))
    critic = jax.tree.map(lambda p: 30 * p, state.critic_params)

    def objective(actor_params):
        return -float(agent.actor_loss(actor_params, critic, obs))

    grad = jax.jit(jax.grad(agent.actor_loss))
    params = state.actor_params
    start = objective(params)
    for _ in range(20):
        params = jax.tree.map(lambda p, g: p - 1e-2 * g, params, grad(params, critic, obs))
    assert objective(params) > start


def test_learning_rate_decays_linearly_to_its_final_fraction():
    optimizer = make_optimizer("sgd", 1.0, 0.0, num_updates=4, lr_final_fraction=0.1)
    params = {"w": jnp.zeros(())}
    state = optimizer.init(params)
    steps = []
    for _ in range(6):
        updates, state = optimizer.update({"w": jnp.ones(())}, state, params)
        steps.append(-float(updates["w"]))
    np.testing.assert_allclose(steps, [1.0, 0.775, 0.55, 0.325, 0.1, 0.1], rtol=1e-6)


def test_gradient_clipping_bounds_the_update():
    optimizer = make_optimizer("sgd", 1.0, max_grad_norm=1.0)
    params = {"w": jnp.zeros(2)}
    updates, _ = optimizer.update({"w": jnp.array([3.0, 4.0])}, optimizer.init(params), params)
    np.testing.assert_allclose(updates["w"], [-0.6, -0.8], rtol=1e-6)


def _td3_agent(**overrides):
    config = AgentConfig(critic_output="linear", optimizer="adam", actor_lr=1e-2,
                         critic_lr=1e-2, **overrides)
    agent = make_ddpg(config, SCALE)
    return agent, agent.init(jax.random.key(9), 34)


def test_twin_critics_bootstrap_from_the_smaller_target_q():
    agent, state = _td3_agent(twin_critics=True)
    assert all(leaf.shape[0] == 2 for leaf in jax.tree.leaves(state.critic_params))
    batch = _batch(jax.random.key(10))
    next_action = agent.act(state.target_actor_params, batch.next_obs)
    both = agent.critic_values(state.target_critic_params, batch.next_obs, next_action)
    assert both.shape == (2, 32) and not np.allclose(both[0], both[1])
    expected = batch.reward + 0.99 * (1 - batch.terminated) * jnp.minimum(both[0], both[1])
    q = agent.q_value(state.critic_params, batch.obs, batch.action)
    np.testing.assert_allclose(agent.td_errors(state, batch), expected - q, rtol=1e-5,
                               atol=1e-6)
    _, td, metrics = agent.update(state, batch, jnp.ones(32))
    np.testing.assert_allclose(td, expected - q, rtol=1e-5, atol=1e-6)
    q_both = agent.critic_values(state.critic_params, batch.obs, batch.action)
    both_losses = jnp.mean((expected - q_both) ** 2, axis=-1).sum()
    assert float(metrics.critic_loss) == pytest.approx(float(both_losses), rel=1e-5)


def test_policy_delay_steps_the_actor_every_d_updates_only():
    agent, state = _td3_agent(policy_delay=3)
    update = jax.jit(agent.update)
    batch, weights = _batch(jax.random.key(11)), jnp.ones(32)
    changed = []
    for _ in range(6):
        new_state, _, metrics = update(state, batch, weights)
        changed.append(not jax.tree.all(jax.tree.map(jnp.array_equal, new_state.actor_params,
                                                     state.actor_params)))
        assert (float(metrics.actor_loss) != 0.0) == changed[-1]
        assert not jax.tree.all(jax.tree.map(jnp.array_equal, new_state.critic_params,
                                             state.critic_params))
        state = new_state
    assert changed == [True, False, False, True, False, False]


def test_target_policy_smoothing_perturbs_the_target_by_clipped_noise():
    agent, state = _td3_agent(target_noise_sigma=10.0, target_noise_clip=0.1)
    batch = _batch(jax.random.key(12))
    clean = agent._target(state, batch)
    noisy = agent._target(state, batch, jax.random.key(13))
    assert not np.allclose(clean, noisy)
    np.testing.assert_array_equal(agent._target(state, batch, jax.random.key(13)), noisy)
    zero_clip = _td3_agent(target_noise_sigma=10.0, target_noise_clip=0.0)[0]
    np.testing.assert_array_equal(zero_clip._target(state, batch, jax.random.key(13)), clean)
    disabled = _td3_agent(target_noise_sigma=0.0)[0]
    np.testing.assert_array_equal(disabled._target(state, batch, jax.random.key(13)), clean)


def test_policy_average_is_a_moving_average_of_the_actor():
    agent, state = _td3_agent(policy_average=0.9)
    assert agent.policy_params(state) is state.averaged_actor_params
    new_state, _, _ = agent.update(state, _batch(jax.random.key(14)), jnp.ones(32))
    expected = soft_update(state.averaged_actor_params, new_state.actor_params, 0.9)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8),
                 new_state.averaged_actor_params, expected)
    plain, plain_state = _td3_agent()
    assert plain.policy_params(plain_state) is plain_state.actor_params
