"""PPO pieces against hand-computed values, and the fused PPO program on a tiny run."""

from __future__ import annotations

import dataclasses
import json
import math
import re
import shutil
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.sharding import PartitionSpec as P
from tiny_runs import learning_columns, metrics_rows

import train
from uavdef_jax import evaluate
from uavdef_jax.agents.ppo import (
    Batch,
    OwnCritic,
    TeamCritic,
    clipped_surrogate_loss,
    gaussian_entropy,
    gaussian_log_prob,
    generalised_advantages,
    make_ppo,
    normalise,
    value_loss,
)
from uavdef_jax.config import AgentConfig, ConfigError, load_config
from uavdef_jax.devices import DATA_AXIS, device_mesh
from uavdef_jax.training import make_train
from uavdef_jax.training.ppo_program import make_ppo_trainer
from uavdef_jax.training.runner import Member, initial_state, run_members
from uavdef_jax.training.traced import (
    TRACEABLE_FIELDS,
    Hyperparameters,
    field_value,
    stacked_values,
    with_values,
)

ROOT = Path(__file__).resolve().parents[1]
SCALE = (2.0, 1.0)
OBS_DIM = 34
# MAPPO at a tiny size: 4 env slots of 3 UAVs, rollouts of 8 cycles, 6-cycle episodes (so
# that episodes end inside every rollout), 2 epochs of 2 minibatches, 2 iterations.
TINY_PPO = ["env.num_uavs=3", "env.params.max_steps=6", "agent.actor_hidden=[16]",
            "agent.critic_hidden=[16]", "agent.team_embedding=8", "agent.ppo_epochs=2",
            "agent.ppo_minibatches=2", "train.num_envs=4", "train.steps_per_iteration=8",
            "train.total_env_steps=64", "train.greedy_eval_episodes=4"]


def test_advantages_bootstrap_a_truncation_and_not_a_termination_in_one_batch():
    """Column 0 is truncated after step 1 (bootstrapped from its final observation's
    value, 9), column 1 terminates there (no bootstrap); the trace stops in both."""
    rewards = jnp.array([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]])
    values = jnp.array([[0.5, 0.5], [1.0, 1.0], [1.5, 1.5]])
    next_values = jnp.array([[1.0, 1.0], [9.0, 9.0], [2.0, 2.0]])
    terminated = jnp.array([[0.0, 0.0], [0.0, 1.0], [0.0, 0.0]])
    done = jnp.array([[0.0, 0.0], [1.0, 1.0], [0.0, 0.0]])
    advantages, targets = generalised_advantages(rewards, values, next_values, terminated,
                                                 done, gamma=0.9, gae_lambda=0.5)
    # deltas: column 0: 1 + 0.9 - 0.5 = 1.4, 2 + 8.1 - 1 = 9.1, 3 + 1.8 - 1.5 = 3.3;
    # column 1 at step 1: 2 - 1 = 1.0. A_t = delta_t + 0.45 (1 - done_t) A_{t+1}.
    expected = np.array([[1.4 + 0.45 * 9.1, 1.4 + 0.45 * 1.0], [9.1, 1.0], [3.3, 3.3]])
    np.testing.assert_allclose(advantages, expected, rtol=1e-6)
    np.testing.assert_allclose(targets, expected + np.asarray(values), rtol=1e-6)


def test_the_last_step_of_a_rollout_is_bootstrapped_from_its_next_value():
    advantages, _ = generalised_advantages(
        jnp.array([0.0, 0.0]), jnp.array([0.0, 0.0]), jnp.array([0.0, 10.0]),
        jnp.zeros(2), jnp.zeros(2), gamma=0.5, gae_lambda=1.0)
    np.testing.assert_allclose(advantages, [2.5, 5.0], rtol=1e-6)


def test_clipped_surrogate_takes_the_pessimistic_side_of_the_clip():
    ratio = np.array([1.5, 0.5, 1.0, 0.5])
    advantages = jnp.array([1.0, 1.0, -2.0, -1.0])
    old = jnp.zeros(4)
    loss = clipped_surrogate_loss(jnp.log(ratio), old, advantages, clip_range=0.2)
    # min(r A, clip(r) A): 1.2 (clipped above), 0.5 (not clipped: a drop is kept),
    # -2.0, -0.8 (clipped: the larger loss is kept).
    assert float(loss) == pytest.approx(-(1.2 + 0.5 - 2.0 - 0.8) / 4, rel=1e-6)


def test_value_loss_and_advantage_normalisation():
    assert float(value_loss(jnp.array([1.0, 3.0]), jnp.array([0.0, 1.0]))) == \
        pytest.approx(0.5 * (1 + 4) / 2)
    normalised = normalise(jnp.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_allclose(normalised, (np.arange(1, 5) - 2.5) / math.sqrt(1.25),
                               rtol=1e-5)


def test_gaussian_log_probability_and_entropy():
    log_std = jnp.array([0.0, math.log(2.0)])
    log_prob = gaussian_log_prob(jnp.array([0.5, -1.0]), jnp.zeros(2), log_std)
    # z = 0.5 and -0.5: -0.125 - 0.125 - log 2 - log(2 pi).
    assert float(log_prob) == pytest.approx(-0.25 - math.log(2.0) - math.log(2 * math.pi),
                                            rel=1e-6)
    assert float(gaussian_entropy(log_std)) == pytest.approx(
        math.log(2.0) + 1.0 + math.log(2 * math.pi), rel=1e-6)


def test_team_critic_is_invariant_to_the_order_of_team_mates_at_any_size():
    critic = TeamCritic(hidden=(16,), embedding=8)
    team = jax.random.normal(jax.random.key(0), (5, OBS_DIM))
    params = critic.init(jax.random.key(1), team)
    values = critic.apply(params, team)
    order = jnp.array([3, 0, 4, 1, 2])
    np.testing.assert_allclose(critic.apply(params, team[order]), values[order], rtol=1e-5)
    mates_shuffled = team[jnp.array([0, 2, 4, 1, 3])]  # UAV 0 first, its mates reordered
    assert float(critic.apply(params, mates_shuffled)[0]) == pytest.approx(float(values[0]),
                                                                           rel=1e-5)
    assert critic.apply(params, team[:1]).shape == (1,)
    assert critic.apply(params, jnp.concatenate([team, team])).shape == (10,)
    assert np.ptp(np.asarray(values)) > 0  # the values differ: not a constant network


def test_own_critic_reads_each_uav_alone():
    critic = OwnCritic(hidden=(16,))
    team = jax.random.normal(jax.random.key(0), (3, OBS_DIM))
    params = critic.init(jax.random.key(1), team)
    together = critic.apply(params, team)
    alone = [float(critic.apply(params, team[i:i + 1])[0]) for i in range(3)]
    np.testing.assert_allclose(together, alone, rtol=1e-5)


def test_actions_are_the_clipped_sample_and_the_greedy_action_the_clipped_mean():
    agent = make_ppo(AgentConfig(kind="ppo", actor_hidden=(8,), critic_hidden=(8,),
                                 actor_output="clip", log_std_init=1.0), SCALE)
    state = agent.init(jax.random.key(0), OBS_DIM, 3)
    obs = jax.random.normal(jax.random.key(1), (3, OBS_DIM))
    u, action, log_prob = agent.sample(state.params, obs, jax.random.key(2))
    np.testing.assert_allclose(action, np.clip(u, -1, 1) * np.array(SCALE), rtol=1e-6)
    assert np.any(np.abs(np.asarray(u)) > 1)  # std e: some samples leave the bounds
    mean = agent.actor.apply(state.params["actor"], obs, squash=False)
    np.testing.assert_allclose(log_prob, gaussian_log_prob(u, mean, state.params["log_std"]))
    greedy = agent.act(agent.policy_params(state), obs)
    np.testing.assert_allclose(greedy, np.clip(mean, -1, 1) * np.array(SCALE), rtol=1e-6)


def test_updates_on_one_batch_fit_its_value_targets():
    agent = make_ppo(AgentConfig(kind="ppo", critic_input="team", actor_hidden=(16,),
                                 critic_hidden=(32,), optimizer="adam", actor_lr=1e-2,
                                 critic_lr=1e-2), SCALE)
    state = agent.init(jax.random.key(0), OBS_DIM, 3)
    keys = jax.random.split(jax.random.key(1), 3)
    obs = jax.random.normal(keys[0], (16, 3, OBS_DIM))
    u, _, log_prob = agent.sample(state.params, obs, keys[1])
    batch = Batch(obs=obs, u=u, old_log_prob=log_prob,
                  advantages=jax.random.normal(keys[2], (16, 3)),
                  targets=jnp.tanh(obs[..., 0]))
    update = jax.jit(agent.update)
    first = None
    for _ in range(50):
        state, metrics = update(state, batch)
        first = metrics if first is None else first
    assert int(state.update_count) == 50
    assert float(first.approx_kl) == pytest.approx(0.0, abs=1e-6)  # the rollout's policy
    assert float(metrics.value_loss) < 0.2 * float(first.value_loss)


@pytest.mark.parametrize(("override", "message"), [
    ("agent.critic_input=central", "agent.critic_input"),
    ("agent.ppo_minibatches=0", "agent.ppo_minibatches=0 is invalid: must be > 0"),
    ("agent.ppo_minibatches=5", "32 team steps do not split into that many"),
    ("agent.gae_lambda=1.5", "agent.gae_lambda=1.5 is invalid: must be in [0, 1]"),
    ("agent.clip_range=-0.1", "agent.clip_range=-0.1 is invalid: must be >= 0"),
    ("agent.critic_neighbour_actions=true", "PPO's centralised critic is agent.critic_input"),
    ("train.num_devices=3", "train.num_devices=3 is invalid: train.num_envs=4 is not a "
                            "multiple of it"),
    ("agent.ppo_minibatches=32 train.num_devices=2",
     "train.num_devices=2 is invalid: a minibatch's team steps (num_envs * "
     "steps_per_iteration / agent.ppo_minibatches)=1 is not a multiple of it"),
])
def test_a_bad_ppo_config_is_refused_naming_the_field(override, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        load_config(ROOT / "configs/mappo.yaml", [*TINY_PPO, *override.split()])


@pytest.fixture(scope="module")
def tiny_trainer():
    return make_ppo_trainer(load_config(ROOT / "configs/mappo.yaml", TINY_PPO))


def test_a_rollout_bootstraps_from_the_next_observation_unless_the_episode_ended(
        tiny_trainer):
    state = tiny_trainer.init(jax.random.key(0))
    _, rollout, (episodes, *_rest) = jax.jit(tiny_trainer.collect)(state, jax.random.key(1))
    done = np.asarray(rollout.done[:-1, :, 0]) > 0
    assert int(episodes) == int(np.sum(rollout.done[..., 0])) > 0
    same = np.asarray(rollout.next_value[:-1]) == np.asarray(rollout.value[1:])
    assert same[~done].all()  # within an episode: V of the very next observation
    assert not same[done].all(axis=-1).any()  # after a reset: V of the final observation


def test_the_fused_program_trains_seeds_in_one_vmapped_program(tiny_trainer):
    train = jax.jit(jax.vmap(make_train(tiny_trainer.config)))
    states, metrics = train(jax.random.split(jax.random.key(0), 2))
    assert tiny_trainer.config.num_iterations == 2
    np.testing.assert_array_equal(metrics.updates, [[4, 4], [4, 4]])
    np.testing.assert_array_equal(metrics.env_steps, [[32, 32], [32, 32]])
    np.testing.assert_array_equal(states.agent.update_count, [8, 8])
    assert np.isfinite(np.asarray(metrics.value_loss_sum)).all()
    assert int(np.sum(metrics.outcomes)) == int(np.sum(metrics.episodes)) > 0
    first, second = (jax.tree.map(lambda x, i=i: x[i], states.agent.params) for i in (0, 1))
    assert not np.allclose(first["log_std"], second["log_std"])  # the seeds differ
    outcomes = tiny_trainer.greedy_outcomes(first["actor"], jax.random.key(3), 4)
    assert outcomes.shape == (4,) and set(np.asarray(outcomes).tolist()) <= {1, 2, 3, 4}


def _tiny_train_args(run_dir: Path) -> list[str]:
    """train.py arguments of the tiny MAPPO run on both devices: 4 chunks, checkpoints at
    2 and 4."""
    sets = [arg for override in TINY_PPO + ["train.num_chunks=4",
                                            "train.checkpoint_every_chunks=2",
                                            "train.total_env_steps=256"]
            for arg in ("--set", override)]
    return ["--config", str(ROOT / "configs/mappo.yaml"), "--run-dir", str(run_dir),
            "--no-progress", "--devices", "2", *sets]


def test_train_py_runs_ppo_resumes_it_exactly_and_evaluate_reads_its_policy(tmp_path):
    whole, killed = tmp_path / "whole", tmp_path / "killed"
    assert train.main(_tiny_train_args(whole)) == 0
    assert load_config(whole / "config.yaml").train.num_devices == 2
    rows = learning_columns(metrics_rows(whole))
    assert [row["updates"] for row in rows] == ["8", "16", "24", "32"]
    for column in ("policy_loss", "value_loss", "entropy", "approx_kl", "clip_fraction",
                   "policy_log_std/0", "params/critic/Dense_0/kernel/var"):
        assert np.isfinite(float(rows[-1][column])), column
    assert "noise_sigma" not in rows[-1] and "q_mean" not in rows[-1]
    shutil.copytree(whole, killed)
    shutil.rmtree(killed / "checkpoints" / "4")  # as a kill after checkpoint 2 leaves it
    assert train.main(_tiny_train_args(killed) + ["--resume"]) == 0
    assert learning_columns(metrics_rows(killed)) == rows
    assert evaluate.main(["--run-dir", str(whole), "--episodes", "8", "--no-figures",
                          "--checkpoint", "best"]) == 0
    assert json.loads((whole / "eval.json").read_text())["learned"]["episodes"] == 8


def test_ppo_s_traced_fields_vary_inside_one_program(tiny_trainer):
    config = tiny_trainer.config
    other = dataclasses.replace(config, agent=dataclasses.replace(
        config.agent, actor_lr=1e-2, critic_lr=1e-2, gamma=0.9, reward_scale=0.1,
        max_grad_norm=0.0, lr_final_fraction=0.5, gae_lambda=0.5, clip_range=0.05,
        entropy_coef=0.1, value_coef=2.0, log_std_init=0.0))
    names = tuple(name for name in TRACEABLE_FIELDS
                  if field_value(config, name) != field_value(other, name))
    assert {name.split(".")[1] for name in names} == {
        "actor_lr", "critic_lr", "gamma", "reward_scale", "max_grad_norm",
        "lr_final_fraction", "gae_lambda", "clip_range", "entropy_coef", "value_coef",
        "log_std_init"}

    def run(values, key):
        member = make_ppo_trainer(with_values(config, values))
        return member.run_iterations(member.init(key), 2)

    states, metrics = jax.jit(jax.vmap(run))(stacked_values([config, other], names),
                                             jax.random.split(jax.random.key(0), 2))
    np.testing.assert_allclose(states.agent.params["log_std"][:, 0], [-0.5, 0.0], atol=0.1)
    entropy = np.asarray(metrics.entropy_sum)
    assert np.isfinite(entropy).all() and entropy[1, 0] > entropy[0, 0]


def test_each_member_of_a_sweep_starts_from_its_own_initial_log_std(tiny_trainer, tmp_path):
    """The runner builds a member's fresh state from its own traced values, not from the
    first member's config (a sweep over agent.log_std_init once started every member at
    the first one's)."""
    config = tiny_trainer.config
    members = [Member(dataclasses.replace(config, agent=dataclasses.replace(
        config.agent, log_std_init=value)), tmp_path / str(value)) for value in (-0.5, -1.5)]
    state = run_members(members, progress=False).state
    np.testing.assert_allclose(state.agent.params["log_std"][:, 0], [-0.5, -1.5], atol=0.1)
    own = Hyperparameters({"agent.log_std_init": np.float32(-1.25)})
    np.testing.assert_array_equal(initial_state(tiny_trainer, 0, own).agent.params["log_std"],
                                  [-1.25, -1.25])


def test_a_data_parallel_ppo_update_equals_the_update_on_the_whole_minibatch(tiny_trainer):
    """Two devices with half a minibatch each (advantages normalised over both, gradients
    averaged) take the very step of one device with all of it."""
    config = tiny_trainer.config.agent
    one = make_ppo(config, SCALE, num_updates=10)
    split = make_ppo(config, SCALE, num_updates=10, gradient_axis=DATA_AXIS)
    state = one.init(jax.random.key(0), OBS_DIM, 3)
    keys = jax.random.split(jax.random.key(1), 5)
    batch = Batch(obs=jax.random.normal(keys[0], (8, 3, OBS_DIM)),
                  u=jax.random.normal(keys[1], (8, 3, 2)),
                  old_log_prob=jax.random.normal(keys[2], (8, 3)) - 2.0,
                  advantages=3.0 * jax.random.normal(keys[3], (8, 3)) + 1.0,
                  targets=jax.random.normal(keys[4], (8, 3)))
    sharded = jax.jit(jax.shard_map(split.update, mesh=device_mesh(2),
                                    in_specs=(P(), P(DATA_AXIS)), out_specs=(P(), P()),
                                    check_vma=False))
    expected_state, expected_metrics = jax.jit(one.update)(state, batch)
    got_state, got_metrics = sharded(state, batch)
    for want, got in zip(jax.tree.leaves((expected_state, expected_metrics)),
                         jax.tree.leaves((got_state, got_metrics)), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_two_devices_collect_one_device_s_rollout_and_learn_in_step(tiny_trainer):
    """The first rollout (before any update) is the same on one and on two devices, and
    the two-device run takes as many gradient steps, with finite losses."""
    runs = {devices: jax.jit(make_train(dataclasses.replace(
        tiny_trainer.config, train=dataclasses.replace(tiny_trainer.config.train,
                                                      num_devices=devices))))(
        jax.random.key(5)) for devices in (1, 2)}
    (one_state, one), (two_state, two) = runs[1], runs[2]
    for name in ("episodes", "length_sum", "outcomes", "env_steps", "updates"):
        np.testing.assert_array_equal(getattr(two, name)[0], getattr(one, name)[0])
    np.testing.assert_allclose(two.return_sum[0], one.return_sum[0], rtol=1e-5)
    assert two_state.obs.shape == (2, 2) + one_state.obs.shape[1:]  # [devices, slots, ...]
    assert int(two_state.agent.update_count) == int(one_state.agent.update_count) == 8
    assert np.isfinite(np.asarray(two.value_loss_sum)).all()
