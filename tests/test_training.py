"""The fused training program: compiles once, is reproducible, and learns."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.agents import (
    DDPG,
    add_exploration_noise,
    make_ddpg,
    perturb_action,
)
from uavdef_jax.config import AgentConfig, config_from_dict
from uavdef_jax.replay import Transition, make_uniform_replay
from uavdef_jax.training.program import make_train, make_trainer, update_keys

SCALE = (2.0, 1.0)

TINY = {
    "agent": {"actor_hidden": [32, 32], "critic_hidden": [32, 32]},
    "replay": {"capacity": 4096, "batch_size": 32, "staging": True, "staging_keep_fraction": 0.5},
    "train": {"num_envs": 8, "total_env_steps": 8 * 120, "warmup_env_steps": 8 * 10,
              "steps_per_iteration": 2, "replay_ratio": 0.8},  # 80 agent steps -> 2 updates of 32
}


def _config(**sections):
    raw = {name: {**TINY.get(name, {}), **sections.get(name, {})} for name in
           set(TINY) | set(sections)}
    return config_from_dict(raw)


@pytest.fixture(scope="module")
def tiny_train():
    config = _config()
    return config, jax.jit(make_train(config))


def _leaves_equal(a, b):
    return all(np.array_equal(x, y) for x, y in
               zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_same_seed_identical_and_different_seeds_differ(tiny_train):
    config, train = tiny_train
    state_a, metrics_a = train(jax.random.key(0))
    state_b, metrics_b = train(jax.random.key(0))
    state_c, metrics_c = train(jax.random.key(1))
    assert _leaves_equal(metrics_a, metrics_b)
    assert _leaves_equal(state_a.agent.actor_params, state_b.agent.actor_params)
    assert int(np.sum(metrics_a.episodes)) > 0
    assert not np.array_equal(metrics_a.critic_loss_sum, metrics_c.critic_loss_sum)
    assert not _leaves_equal(state_a.agent.actor_params, state_c.agent.actor_params)


def test_counters_follow_the_config(tiny_train):
    config, train = tiny_train
    state, metrics = train(jax.random.key(0))
    iterations = config.num_iterations  # 120 env steps per slot / 2 per iteration
    assert iterations == 60 and config.warmup_iterations == 5
    assert int(state.iteration) == iterations
    assert np.array_equal(np.asarray(metrics.updates),
                          [0] * 5 + [2] * 55)
    assert int(state.agent.update_count) == 110
    kept_per_iteration = 8 * 2 * 5 // 2  # staging keeps half of num_envs * steps * num_uavs
    assert int(state.replay.size) == iterations * kept_per_iteration
    assert int(np.sum(metrics.env_steps)) == config.train.total_env_steps
    outcomes = np.asarray(metrics.outcomes).sum(axis=(0, 1))
    assert outcomes[0] == 0 and outcomes.sum() == int(np.sum(metrics.episodes))
    assert np.all(np.isfinite(np.asarray(metrics.critic_loss_sum)))


def _bandit_batch(key, size):
    """A contextual bandit: Q(s, a) = r = -|a - a*(s)|^2 in normalised units, no bootstrap."""
    obs_key, action_key = jax.random.split(key)
    obs = jax.random.normal(obs_key, (size, 34))
    action = jax.random.uniform(action_key, (size, 2), minval=-1, maxval=1) * jnp.array(SCALE)
    return Transition(obs=obs, action=action, reward=_bandit_reward(obs, action),
                      next_obs=obs, discount=jnp.zeros(size))


def _best_action(obs):
    return jnp.tanh(obs[:, :2]) * jnp.array(SCALE)


def _bandit_reward(obs, action):
    return -jnp.sum(jnp.square((action - _best_action(obs)) / jnp.array(SCALE)), axis=-1)


def _bandit_policy_error(actor_loss=None, critic_lr=1e-3, updates=600):
    """Mean |mu(s) - a*(s)| (normalised) after DDPG updates from a replay buffer."""
    config = AgentConfig(actor_hidden=(64, 64), critic_hidden=(64, 64), critic_output="linear",
                         optimizer="adam", actor_lr=1e-3, critic_lr=critic_lr)
    agent = make_ddpg(config, SCALE)
    if actor_loss is not None:
        agent = type("PatchedDDPG", (type(agent),), {"actor_loss": actor_loss})(
            **{name: getattr(agent, name) for name in agent.__dataclass_fields__})
    replay = make_uniform_replay(capacity=4096, add_batch_size=4096, sample_batch_size=128)
    data = _bandit_batch(jax.random.key(0), 4096)
    buffer = replay.add(replay.init(jax.tree.map(lambda x: x[0], data)), data)

    @jax.jit
    def train(state, key):
        def one_update(state, key):
            sample = replay.sample(buffer, key, 1.0)
            return agent.update(state, sample.experience, sample.weights)[0], None

        return jax.lax.scan(one_update, state, jax.random.split(key, updates))[0]

    state = train(agent.init(jax.random.key(1), 34), jax.random.key(2))
    held_out = jax.random.normal(jax.random.key(3), (1024, 34))
    error = (agent.act(state.actor_params, held_out) - _best_action(held_out)) / jnp.array(SCALE)
    return float(jnp.mean(jnp.abs(error)))


def test_tiny_budget_learning_fails_with_a_broken_gradient():
    """DDPG from replay learns a bandit; a flipped actor gradient or a frozen critic does not."""
    untrained_error = 0.5  # measured 0.56: mu(s) starts near 0 and |tanh(x)| averages ~0.6
    learned = _bandit_policy_error()
    assert learned < 0.5 * untrained_error, learned

    def wrong_way(self, actor_params, critic_params, obs, neighbour_action=None):
        return -DDPG.actor_loss(self, actor_params, critic_params, obs, neighbour_action)

    assert _bandit_policy_error(actor_loss=wrong_way) > untrained_error
    assert _bandit_policy_error(critic_lr=0.0) > 2 * learned


def test_collected_transitions_chain_and_end_at_the_pre_reset_observation():
    config = _config(train={"steps_per_iteration": 80, "total_env_steps": 8 * 160})
    trainer = make_trainer(config)
    state = jax.jit(trainer.init)(jax.random.key(4))
    _, transitions, (episodes, *_) = jax.jit(trainer.collect)(state, jax.random.key(5),
                                                              jnp.int32(0))
    obs, next_obs = np.asarray(transitions.obs), np.asarray(transitions.next_obs)
    assert obs.shape == (80, 8, 5, 34) and transitions.action.shape == (80, 8, 5, 2)
    chained = np.all(next_obs[:-1] == obs[1:], axis=(2, 3))  # [T - 1, E]
    ended = np.asarray(transitions.discount)[:-1, :, 0] == 0
    assert int(episodes) > 0 and ended.any()
    assert np.all(chained[~ended]) and not np.any(chained[ended])
    bound = np.array(SCALE)
    assert np.all(np.abs(np.asarray(transitions.action)) <= bound)


def test_an_update_every_few_iterations_when_the_ratio_asks_for_less_than_one():
    config = _config(train={"replay_ratio": 0.1})  # 80 agent steps * 0.1 / 32 = 1/4 update
    assert (config.updates_per_iteration, config.iterations_per_update) == (1, 4)
    state, metrics = jax.jit(make_train(config))(jax.random.key(6))
    updates = np.asarray(metrics.updates)
    assert np.array_equal(np.flatnonzero(updates), np.arange(5, 60, 4))
    assert int(state.agent.update_count) == config.num_updates == 14
    assert config.effective_replay_ratio == pytest.approx(0.1)


def test_n_step_transitions_in_the_program_sum_the_rewards_ahead():
    config = _config(agent={"n_step": 3, "gamma": 0.5},
                     train={"steps_per_iteration": 40, "total_env_steps": 8 * 80})
    trainer = make_trainer(config)
    state = jax.jit(trainer.init)(jax.random.key(7))
    collect = jax.jit(trainer.collect)
    state, one = collect(state, jax.random.key(8), jnp.int32(0))[:2]
    state, two = collect(state, jax.random.key(9), jnp.int32(1))[:2]
    reward = np.concatenate([one.reward, two.reward])  # [80, E, N]: the n-step returns
    obs = np.concatenate([one.obs, two.obs])
    discount = np.concatenate([one.discount, two.discount])
    ongoing = discount[2:] == 0.125  # three steps, no episode end in between
    assert ongoing.mean() > 0.5 and set(np.unique(discount)) <= {0.0, 0.5, 0.25, 0.125}
    single = make_trainer(_config(agent={"gamma": 0.5},
                                  train={"steps_per_iteration": 40,
                                         "total_env_steps": 8 * 80}))
    fresh = jax.jit(single.init)(jax.random.key(7))  # as the n-step trainer's
    s1, a = jax.jit(single.collect)(fresh, jax.random.key(8), jnp.int32(0))[:2]
    b = jax.jit(single.collect)(s1, jax.random.key(9), jnp.int32(1))[1]
    r1 = np.concatenate([a.reward, b.reward])  # the same episodes, 1-step rewards
    # The first n - 1 = 2 cycles store 1-step transitions; cycle c >= 2 stores the one of c - 2,
    # so the steps of cycles 0 and 1 are stored twice (1-step, then n-step).
    obs1 = np.concatenate([a.obs, b.obs])
    np.testing.assert_array_equal(obs[:2], obs1[:2])
    np.testing.assert_array_equal(discount[:2], np.concatenate([a.discount, b.discount])[:2])
    np.testing.assert_array_equal(obs[2:], obs1[:-2])
    expected = r1[:-2] + 0.5 * r1[1:-1] + 0.25 * r1[2:]
    np.testing.assert_allclose(reward[2:][ongoing], expected[ongoing], rtol=1e-5, atol=1e-6)


def test_correlated_exploration_noise_is_carried_and_drives_the_actions():
    config = _config(agent={"noise_correlation": 0.9, "noise_sigma_min": 0.1,
                            "noise_sigma_max": 0.3},
                     train={"steps_per_iteration": 1, "num_envs": 64, "total_env_steps": 64 * 120,
                            "warmup_env_steps": 64 * 10})
    trainer = make_trainer(config)
    state = jax.jit(trainer.init)(jax.random.key(10))
    assert state.noise.shape == (64, 5, 2) and not np.any(state.noise)
    collect = jax.jit(trainer.collect)
    first, transitions = collect(state, jax.random.key(11), jnp.int32(0))[:2]
    second = collect(first, jax.random.key(12), jnp.int32(1))[0]
    greedy = trainer.agent.act(state.agent.actor_params, transitions.obs[0])
    sigma = trainer.exploration_sigma(jnp.int32(0))
    expected = perturb_action(greedy, first.noise, sigma[:, None], trainer.agent.action_scale)
    np.testing.assert_allclose(transitions.action[0], expected, rtol=1e-6, atol=1e-6)
    # From zeros the first draw has std sqrt(1 - 0.81); the next keeps 0.9 of it.
    assert float(jnp.std(first.noise)) == pytest.approx(np.sqrt(0.19), rel=0.1)
    kept = jnp.sum(first.noise * second.noise) / jnp.sum(first.noise**2)
    assert float(kept) == pytest.approx(0.9, abs=0.1)
    white = make_trainer(_config(train={"num_envs": 64, "steps_per_iteration": 1}))  # rho 0
    state = jax.jit(white.init)(jax.random.key(10))
    key = jax.random.key(13)
    _, transitions = jax.jit(white.collect)(state, key, jnp.int32(0))[:2]
    noise_key = jax.random.split(jax.random.split(key, 1)[0])[0]
    greedy = white.agent.act(state.agent.actor_params, transitions.obs[0])
    expected = add_exploration_noise(noise_key, greedy, white.exploration_sigma(0)[:, None],
                                     white.agent.action_scale)
    np.testing.assert_allclose(transitions.action[0], expected, rtol=1e-6, atol=1e-6)  # white


def test_an_updates_replay_sample_and_target_noise_share_no_key():
    """The update key is split once into named keys: the sampler's own splits of its key
    never give the target-noise key (with `fold_in(key, 1)` they did: partitionable
    Threefry's `split(key)[1]` is that key)."""
    for seed in range(4):
        key = jax.random.key(seed)
        keys = update_keys(key)
        noise = np.asarray(jax.random.key_data(keys.target_noise))
        derived = [keys.sample, key] + [k for n in (2, 3, 4)
                                        for k in jax.random.split(keys.sample, n)]
        assert not any(np.array_equal(noise, np.asarray(jax.random.key_data(k)))
                       for k in derived)
        assert not np.array_equal(np.asarray(jax.random.key_data(keys.sample)),
                                  np.asarray(jax.random.key_data(key)))
