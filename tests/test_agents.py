"""DDPG pieces against hand-computed values."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.agents import (
    add_exploration_noise,
    average_decay,
    bin_centres,
    bounded_action,
    correlated_noise,
    exploration_scales,
    hl_gauss_probs,
    make_ddpg,
    make_optimizer,
    noise_multiplier,
    perturb_action,
    soft_update,
    td_target,
    weighted_squared_td,
)
from uavdef_jax.config import AgentConfig
from uavdef_jax.replay import Transition

SCALE = (2.0, 1.0)


def test_td_target_bootstraps_with_the_transition_s_discount():
    reward = jnp.array([1.0, 1.0, -2.0])
    discount = jnp.array([0.9, 0.0, 0.81])  # 1 step; terminated; 2 steps (or a timeout)
    next_q = jnp.array([10.0, 10.0, 4.0])
    target = td_target(reward, discount, next_q, reward_scale=0.5)
    np.testing.assert_allclose(target, [0.5 + 9.0, 0.5, -1.0 + 0.81 * 4.0], rtol=1e-6)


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


def test_exploration_scales_spread_evenly_over_the_slots():
    np.testing.assert_allclose(exploration_scales(5, 0.1, 0.5), [0.1, 0.2, 0.3, 0.4, 0.5],
                               rtol=1e-6)
    np.testing.assert_allclose(exploration_scales(1, 0.1, 0.5), [0.5])
    np.testing.assert_allclose(exploration_scales(3, 0.2, 0.2), [0.2, 0.2, 0.2])


def test_noise_multiplier_decays_linearly_over_progress():
    progress = jnp.array([0.0, 0.25, 1.0, 2.0])
    np.testing.assert_allclose(noise_multiplier(progress, 0.2), [1.0, 0.8, 0.2, 0.2],
                               rtol=1e-6)
    np.testing.assert_allclose(noise_multiplier(progress, 1.0), [1.0] * 4)


def test_exploration_noise_is_in_units_of_the_bounds_and_clipped_to_them():
    action = jnp.zeros((4096, 5, 2))
    noisy = add_exploration_noise(jax.random.key(0), action, jnp.full((4096, 5), 3.0), SCALE)
    assert float(jnp.max(jnp.abs(noisy[..., 0]))) == pytest.approx(2.0)
    assert float(jnp.max(jnp.abs(noisy[..., 1]))) == pytest.approx(1.0)
    small = add_exploration_noise(jax.random.key(1), action, jnp.full((4096, 5), 0.1), SCALE)
    assert float(jnp.std(small[..., 0])) == pytest.approx(0.2, rel=0.05)
    assert float(jnp.std(small[..., 1])) == pytest.approx(0.1, rel=0.05)


def test_correlated_noise_by_hand_and_white_at_zero_correlation():
    key = jax.random.key(2)
    draw = jax.random.normal(key, (3, 2))
    previous = jnp.array([[1.0, -2.0], [0.5, 0.0], [0.0, 3.0]])
    np.testing.assert_allclose(correlated_noise(key, previous, 0.6), 0.6 * previous + 0.8 * draw,
                               rtol=1e-6)
    np.testing.assert_array_equal(correlated_noise(key, previous, 0.0), draw)
    action = jnp.zeros((3, 2))
    np.testing.assert_array_equal(perturb_action(action, draw, jnp.full((3,), 0.3), SCALE),
                                  add_exploration_noise(key, action, jnp.full((3,), 0.3), SCALE))


def test_correlated_noise_keeps_unit_variance_and_its_lag_one_correlation():
    def advance(noise, key):
        noise = correlated_noise(key, noise, 0.9)
        return noise, noise

    _, path = jax.lax.scan(advance, jax.random.normal(jax.random.key(3), (2048,)),
                           jax.random.split(jax.random.key(4), 200))  # [200, 2048]
    assert float(jnp.std(path)) == pytest.approx(1.0, abs=0.02)
    lag_one = jnp.mean(path[1:] * path[:-1]) / jnp.mean(path**2)
    assert float(lag_one) == pytest.approx(0.9, abs=0.01)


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
        discount=0.99 * (jnp.arange(size) % 3 != 0).astype(jnp.float32),
    )


def test_update_critic_loss_matches_hand_computation(paper_agent):
    agent, state = paper_agent
    batch, weights = _batch(jax.random.key(4)), jnp.linspace(0.1, 1.0, 32)
    next_q = agent.q_value(state.target_critic_params, batch.next_obs,
                           agent.act(state.target_actor_params, batch.next_obs))
    target = batch.reward + batch.discount * next_q
    q = agent.q_value(state.critic_params, batch.obs, batch.action)
    _, td, metrics = jax.jit(agent.update)(state, batch, weights)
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
    np.testing.assert_allclose(steps, [1.0, 0.7, 0.4, 0.1, 0.1, 0.1], rtol=1e-6)


def test_gradient_clipping_bounds_the_update():
    optimizer = make_optimizer("sgd", 1.0, max_grad_norm=1.0)
    params = {"w": jnp.zeros(2)}
    updates, _ = optimizer.update({"w": jnp.array([3.0, 4.0])}, optimizer.init(params), params)
    np.testing.assert_allclose(updates["w"], [-0.6, -0.8], rtol=1e-6)


def _td3_agent(**overrides):
    """A small learner (two hidden layers: what these tests check does not depend on the
    paper's five) with the TD3 options in `overrides`."""
    config = AgentConfig(actor_hidden=(32, 32), critic_hidden=(32, 32), critic_output="linear",
                         optimizer="adam", actor_lr=1e-2, critic_lr=1e-2, **overrides)
    agent = make_ddpg(config, SCALE)
    return agent, agent.init(jax.random.key(9), 34)


def test_twin_critics_bootstrap_from_the_smaller_target_q():
    agent, state = _td3_agent(twin_critics=True)
    assert all(leaf.shape[0] == 2 for leaf in jax.tree.leaves(state.critic_params))
    batch = _batch(jax.random.key(10))
    next_action = agent.act(state.target_actor_params, batch.next_obs)
    both = agent.critic_values(state.target_critic_params, batch.next_obs, next_action)
    assert both.shape == (2, 32) and not np.allclose(both[0], both[1])
    expected = batch.reward + batch.discount * jnp.minimum(both[0], both[1])
    q = agent.q_value(state.critic_params, batch.obs, batch.action)
    np.testing.assert_allclose(jax.jit(agent.td_errors)(state, batch), expected - q, rtol=1e-5,
                               atol=1e-6)
    _, td, metrics = jax.jit(agent.update)(state, batch, jnp.ones(32))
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


def test_average_decay_forgets_the_initial_weights_early():
    np.testing.assert_allclose(average_decay(jnp.array([0, 1, 8, 10**6]), 0.999),
                               [0.1, 2 / 11, 0.5, 0.999], rtol=1e-6)
    assert float(average_decay(5, 0.0)) == 0.0


def test_policy_average_is_a_moving_average_of_the_actor():
    agent, state = _td3_agent(policy_average=0.9)
    assert agent.policy_params(state) is state.averaged_actor_params
    late = state.replace(update_count=jnp.int32(1000))
    new_state, _, _ = jax.jit(agent.update)(late, _batch(jax.random.key(14)), jnp.ones(32))
    expected = soft_update(state.averaged_actor_params, new_state.actor_params, 0.9)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8),
                 new_state.averaged_actor_params, expected)
    first, _, _ = jax.jit(agent.update)(state, _batch(jax.random.key(14)), jnp.ones(32))
    expected = soft_update(state.averaged_actor_params, first.actor_params, 0.1)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-8),
                 first.averaged_actor_params, expected)
    plain, plain_state = _td3_agent()  # policy_average 0: the average is the online actor
    plain_state, _, _ = jax.jit(plain.update)(plain_state, _batch(jax.random.key(15)),
                                              jnp.ones(32))
    jax.tree.map(np.testing.assert_array_equal, plain.policy_params(plain_state),
                 plain_state.actor_params)


def test_policy_delay_and_target_refresh_follow_the_given_update_index():
    agent, state = _td3_agent(policy_delay=2, target_update_period=4)
    batch, weights = _batch(jax.random.key(15)), jnp.ones(32)
    odd, _, _ = jax.jit(agent.update)(state, batch, weights, update_index=jnp.int32(3))
    assert jax.tree.all(jax.tree.map(jnp.array_equal, odd.actor_params, state.actor_params))
    assert not jax.tree.all(jax.tree.map(jnp.array_equal, odd.target_critic_params,
                                         state.target_critic_params))
    even, _, _ = jax.jit(agent.update)(state, batch, weights, update_index=jnp.int32(4))
    assert not jax.tree.all(jax.tree.map(jnp.array_equal, even.actor_params, state.actor_params))
    assert jax.tree.all(jax.tree.map(jnp.array_equal, even.target_critic_params,
                                     state.target_critic_params))


def test_vmapped_update_with_a_shared_index_keeps_real_branches():
    """Under vmap over seeds, an unbatched index leaves the delay and refresh as `cond`s."""
    agent, state = _td3_agent(policy_delay=2)
    states = jax.tree.map(lambda x: jnp.stack([x, x]), state)
    batch = jax.tree.map(lambda x: jnp.stack([x, x]), _batch(jax.random.key(16)))

    def update(states, index):
        return jax.vmap(agent.update, (0, 0, None, None, None))(
            states, batch, jnp.ones(32), None, index)[0]

    shared = str(jax.make_jaxpr(update)(states, jnp.int32(0)))
    assert shared.count("cond[") == 2
    per_seed = jax.vmap(agent.update, (0, 0, None, None, 0))
    batched = str(jax.make_jaxpr(lambda s, i: per_seed(s, batch, jnp.ones(32), None, i)[0])(
        states, jnp.zeros(2, jnp.int32)))
    assert batched.count("cond[") < 2  # a batched predicate turns the branches into selects


def test_both_learning_rates_reach_their_final_value_with_policy_delay():
    config = AgentConfig(optimizer="sgd", actor_lr=1.0, critic_lr=1.0, policy_delay=2,
                         lr_final_fraction=0.1)
    agent = make_ddpg(config, SCALE, num_updates=8)
    params = {"w": jnp.zeros(())}
    for optimizer, steps in ((agent.critic_optimizer, 8), (agent.actor_optimizer, 4)):
        opt_state = optimizer.init(params)
        rates = []
        for _ in range(steps):
            updates, opt_state = optimizer.update({"w": jnp.ones(())}, opt_state, params)
            rates.append(-float(updates["w"]))
        assert rates[-1] == pytest.approx(0.1) and rates[-2] > 0.1 + 1e-3


def test_layer_norm_critic_normalises_every_hidden_layer():
    agent = make_ddpg(AgentConfig(critic_layer_norm=True, critic_output="linear"), SCALE)
    params = agent.init(jax.random.key(17), 34).critic_params
    norms = [name for name in params["params"] if name.startswith("LayerNorm")]
    assert len(norms) == len(AgentConfig().critic_hidden)
    q = agent.q_value(params, 1e3 * jnp.ones((4, 34)), jnp.ones((4, 2)))
    assert bool(jnp.all(jnp.isfinite(q))) and float(jnp.max(jnp.abs(q))) < 10.0


def test_hl_gauss_labels_are_a_normalised_histogram_centred_on_the_target():
    probs = hl_gauss_probs(jnp.array([0.3, -1.9, 2.0]), -2.0, 2.0, 40, 0.075)
    np.testing.assert_allclose(probs.sum(-1), 1.0, rtol=1e-5)
    mean = probs @ bin_centres(-2.0, 2.0, 40)
    assert float(mean[0]) == pytest.approx(0.3, abs=1e-3)
    edges = np.linspace(-2, 2, 41)
    from math import erf, sqrt
    cdf = [erf((e - 0.3) / (sqrt(2) * 0.075)) for e in edges]
    np.testing.assert_allclose(probs[0], np.diff(cdf) / (cdf[-1] - cdf[0]), atol=1e-6)
    np.testing.assert_allclose(bin_centres(-1.0, 1.0, 4), [-0.75, -0.25, 0.25, 0.75])


def test_histogram_critic_loss_is_the_cross_entropy_to_hl_gauss_labels():
    agent, state = _td3_agent(critic_bins=16, critic_v_min=-1.0, critic_v_max=1.0,
                              twin_critics=True)
    batch, weights = _batch(jax.random.key(18)), jnp.linspace(0.5, 1.0, 32)
    logits = agent.critic_outputs(state.critic_params, batch.obs, batch.action)
    assert logits.shape == (2, 32, 16)
    target = agent._target(state, batch)
    labels = hl_gauss_probs(jnp.clip(target, -1, 1), -1.0, 1.0, 16, 0.75 * 2 / 16)
    expected = sum(float(jnp.mean(weights * -jnp.sum(labels * jax.nn.log_softmax(c), -1)))
                   for c in logits)
    loss, (td, q) = agent.critic_loss(state.critic_params, state, batch, weights)
    assert float(loss) == pytest.approx(expected, rel=1e-5)
    q_first = jax.nn.softmax(logits[0]) @ bin_centres(-1.0, 1.0, 16)
    np.testing.assert_allclose(q, q_first, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(td, target - q_first, rtol=1e-5, atol=1e-6)


def test_histogram_critic_regresses_a_fixed_target():
    """Cross-entropy steps on one batch move the critic's mean Q to the (bootstrap-free) target."""
    agent, state = _td3_agent(critic_bins=32, critic_v_min=-2.0, critic_v_max=2.0)
    batch = _batch(jax.random.key(19))._replace(discount=jnp.zeros(32),
                                                 reward=jnp.linspace(-1.5, 1.5, 32))
    update = jax.jit(agent.update)
    for _ in range(300):
        state, td, _ = update(state, batch, jnp.ones(32))
    assert float(jnp.max(jnp.abs(td))) < 0.1


def test_the_preactivation_penalty_adds_c_mean_u_squared_and_unlocks_a_saturated_actor():
    agent, state = _td3_agent(actor_preactivation_penalty=0.1)
    plain = make_ddpg(dataclasses.replace(agent.config, actor_preactivation_penalty=0.0), SCALE)
    obs = _batch(jax.random.key(11)).obs
    # Saturate the actor: a final bias of 8 puts full throttle and full turn everywhere.
    params = jax.tree_util.tree_map_with_path(
        lambda path, leaf: jnp.full_like(leaf, 8.0) if "Dense_2" in str(path)
        and "bias" in str(path) else leaf, state.actor_params)
    u = agent.actor.apply(params, obs, squash=False)
    np.testing.assert_allclose(agent.actor.squash(u), agent.act(params, obs), rtol=1e-6)
    assert float(jnp.min(jnp.abs(agent.act(params, obs) / jnp.array(SCALE)))) > 0.9999
    with_penalty = agent.actor_loss(params, state.critic_params, obs)
    without = plain.actor_loss(params, state.critic_params, obs)
    assert float(with_penalty - without) == pytest.approx(0.1 * float(jnp.mean(u**2)), rel=1e-5)
    bias = lambda grads: grads["params"]["Dense_2"]["bias"]  # noqa: E731
    saturated_grad = bias(jax.grad(plain.actor_loss)(params, state.critic_params, obs))
    assert float(jnp.max(jnp.abs(saturated_grad))) < 1e-5  # the tanh passes no gradient
    penalty_grad = bias(jax.grad(agent.actor_loss)(params, state.critic_params, obs))
    # d/db_j of 0.1 * mean over [B, 2] of u^2 is 0.1 * 2 * sum_i u_ij / (2B).
    np.testing.assert_allclose(penalty_grad, 0.1 * jnp.mean(u, axis=0), rtol=1e-3)


def test_bounded_action_clips_and_inverts_the_gradient_by_hand():
    u = jnp.array([-1.5, -0.5, 0.0, 0.5, 1.5, 1.5])
    upstream = jnp.array([1.0, 1.0, -2.0, -1.0, -1.0, 1.0])  # dL/da; descent moves u by -g
    np.testing.assert_array_equal(bounded_action(u), [-1.0, -0.5, 0.0, 0.5, 1.0, 1.0])
    _, pullback = jax.vjp(bounded_action, u)
    # lowering u (g > 0) scales by (u + 1) / 2, raising it (g < 0) by (1 - u) / 2
    np.testing.assert_allclose(pullback(upstream)[0],
                               [-0.25, 0.25, -1.0, -0.25, 0.25, 1.25], rtol=1e-6)


def test_a_clip_actor_acts_within_the_bounds_and_learns_through_them():
    agent, state = _td3_agent(actor_output="clip")
    obs = _batch(jax.random.key(12)).obs
    # Push every output far past the upper bound: the action sits at the bound ...
    params = jax.tree_util.tree_map_with_path(
        lambda path, leaf: jnp.full_like(leaf, 3.0) if "Dense_2" in str(path)
        and "bias" in str(path) else leaf, state.actor_params)
    np.testing.assert_allclose(agent.act(params, obs), jnp.broadcast_to(jnp.array(SCALE),
                                                                         (32, 2)))
    # ... and, whatever Q prefers, the gradient is alive and steps back inside.
    u = agent.actor.apply(params, obs, squash=False)
    grad = jax.grad(agent.actor_loss)(params, state.critic_params, obs)
    dq_da = jax.grad(lambda a: jnp.mean(agent.q_value(state.critic_params, obs, a)))(
        agent.act(params, obs)) * jnp.array(SCALE)
    room = jnp.where(dq_da > 0, 1.0 - u, u + 1.0) / 2.0  # negative past the bound
    np.testing.assert_allclose(grad["params"]["Dense_2"]["bias"],
                               -jnp.sum(dq_da * room, axis=0), rtol=1e-4, atol=1e-7)
    assert np.all(np.asarray(dq_da * room) < 0)  # a descent step lowers every u
