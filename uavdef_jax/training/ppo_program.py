"""The fused PPO program: rollouts, advantages and epochs of minibatch updates in one
`lax.scan`.

One iteration = act with the stochastic policy on every env slot for
`rollout_length` cycles (the episodes that end are reset by the env and go on) ->
generalised advantages over the rollout, bootstrapped from each episode's final
observation where it was truncated or the rollout stopped -> `agent.ppo_epochs`
passes over the rollout's team steps, each in `agent.ppo_minibatches` shuffled
minibatches, one gradient step each. A team step (one env slot at one cycle, all its
UAVs) is the unit of sampling, so that MAPPO's team critic always sees whole teams.

`make_ppo_trainer(config)` binds the pieces of a `Config` of ``agent.kind: ppo``
(the rollout is `train.steps_per_iteration` cycles); the chunked CLI runner drives
it exactly as it drives the DDPG `Trainer`, and `uavdef_jax.training.make_train(config)`
returns its pure `train(key)` (one compiled program, vmappable over seeds) as it does
DDPG's.

With `train.num_devices` D > 1 (`uavdef_jax.training.sharding`) device d holds env
slots d * E/D ... (d + 1) * E/D - 1 and plays them on its share of the very draws one
device would make (a rollout with given networks is the same whatever D); it shuffles
its own share of the rollout into the epochs' minibatches (its folded key), and the
gradients and the advantages' moments of every minibatch are averaged over the
devices, so every device takes the same step.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from flax import struct

from uavdef_jax.agents.ppo import PPO, Batch, PPOState, generalised_advantages, make_ppo
from uavdef_jax.config import Config
from uavdef_jax.devices import DATA_AXIS
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.randomize import RandomizedEnv, RandomizedState, make_env
from uavdef_jax.env.state import EnvState
from uavdef_jax.training.episodes import ended_episode_sums, greedy_outcomes
from uavdef_jax.training.sharding import device_key, device_layout, local_slice


@struct.dataclass
class PPOTrainState:
    """Everything the next iteration depends on."""

    agent: PPOState
    env_state: EnvState | RandomizedState  # leaves [num_envs, ...] ([D, num_envs / D, ...])
    obs: jax.Array  # [num_envs, num_uavs, obs_dim]
    episode_return: jax.Array  # [num_envs] running team return (mean over UAVs)
    key: jax.Array  # PRNG key of the next iteration
    iteration: jax.Array  # [] int32, iterations done


class Rollout(NamedTuple):
    """One iteration's cycles, each entry [T, num_envs, num_uavs, ...]."""

    obs: jax.Array  # [T, E, N, obs_dim]
    u: jax.Array  # [T, E, N, 2] sampled actor outputs
    log_prob: jax.Array  # [T, E, N]
    reward: jax.Array  # [T, E, N] scaled by reward_scale
    terminated: jax.Array  # [T, E, N] float 0/1
    done: jax.Array  # [T, E, N] float 0/1, terminated or truncated
    value: jax.Array  # [T, E, N] V(obs)
    next_value: jax.Array  # [T, E, N] V of the step's next (final, if it ended) observation


class PPOIterationMetrics(NamedTuple):
    """Sums over one iteration (the losses summed over its updates)."""

    episodes: jax.Array  # [] int32, episodes that ended
    return_sum: jax.Array  # [] float32, sum of their team returns
    length_sum: jax.Array  # [] int32, sum of their lengths in cycles
    outcomes: jax.Array  # [2, 5] int32, ended episodes by guidance law x outcome code
    updates: jax.Array  # [] int32, gradient steps
    policy_loss_sum: jax.Array  # [] float32
    value_loss_sum: jax.Array  # [] float32
    entropy_sum: jax.Array  # [] float32
    approx_kl_sum: jax.Array  # [] float32
    clip_fraction_sum: jax.Array  # [] float32
    env_steps: jax.Array  # [] int32, env steps collected (num_envs * rollout_length)


@struct.dataclass
class PPOTrainer:
    """The bound components of a PPO run and the pure functions over `PPOTrainState`."""

    config: Config = struct.field(pytree_node=False)
    env: UAVDefenseEnv | RandomizedEnv = struct.field(pytree_node=False)
    env_params: EnvParams
    agent: PPO = struct.field(pytree_node=False)

    @property
    def num_shards(self) -> int:
        """Devices the run is split over (`train.num_devices`)."""
        return self.config.train.num_devices

    @property
    def num_envs(self) -> int:
        return self.config.train.num_envs

    @property
    def local_num_envs(self) -> int:
        """Env slots of one device: num_envs / num_devices."""
        return self.num_envs // self.num_shards

    @property
    def rollout_length(self) -> int:
        """Cycles of every env slot per iteration (`train.steps_per_iteration`)."""
        return self.config.train.steps_per_iteration

    def init(self, key: jax.Array) -> PPOTrainState:
        """Fresh networks and `num_envs` freshly reset episodes (in the device layout of
        `uavdef_jax.training.sharding` with `num_devices` > 1)."""
        agent_key, reset_key, next_key = jax.random.split(key, 3)
        obs, env_state = jax.vmap(self.env.reset, (0, None))(
            jax.random.split(reset_key, self.num_envs), self.env_params)
        state = PPOTrainState(
            agent=self.agent.init(agent_key, self.env_params.observation_dim,
                                  self.env_params.num_uavs),
            env_state=env_state, obs=obs,
            episode_return=jnp.zeros((self.num_envs,), jnp.float32),
            key=next_key, iteration=jnp.zeros((), jnp.int32))
        return device_layout(state, self.num_shards)

    def collect(self, state: PPOTrainState, key: jax.Array):
        """`rollout_length` cycles of the stochastic policy on every (this device's) env
        slot: the advanced state, the `Rollout` and the episode metrics summed over the
        cycles."""
        params = state.agent.params
        step = jax.vmap(self.env.step, (0, 0, 0, None))
        reward_scale = self.agent.config.reward_scale
        num_uavs = self.env_params.num_uavs

        def one_cycle(carry, cycle_key):
            env_state, obs, episode_return = carry
            sample_key, step_key = jax.random.split(cycle_key)
            standard_normal = local_slice(
                jax.random.normal(sample_key, (self.num_envs, num_uavs, 2)), self.num_shards)
            u, action, log_prob = self.agent.sample_with_noise(params, obs, standard_normal)
            next_obs, env_state, reward, terminated, truncated, info = step(
                local_slice(jax.random.split(step_key, self.num_envs), self.num_shards),
                env_state, action, self.env_params)
            done = terminated | truncated
            per_uav = reward.shape
            rollout = Rollout(
                obs=obs, u=u, log_prob=log_prob, reward=reward * reward_scale,
                terminated=_per_uav(terminated, per_uav), done=_per_uav(done, per_uav),
                value=self.agent.values(params["critic"], obs),
                next_value=self.agent.values(params["critic"], info["final_observation"]))
            episode_return = episode_return + jnp.mean(reward, axis=-1)
            metrics = ended_episode_sums(done, episode_return, info)
            episode_return = jnp.where(done, 0.0, episode_return)
            return (env_state, next_obs, episode_return), (rollout, metrics)

        carry = (state.env_state, state.obs, state.episode_return)
        (env_state, obs, episode_return), (rollout, metrics) = jax.lax.scan(
            one_cycle, carry, jax.random.split(key, self.rollout_length))
        state = state.replace(env_state=env_state, obs=obs, episode_return=episode_return)
        return state, rollout, jax.tree.map(lambda m: jnp.sum(m, axis=0), metrics)

    def batch(self, rollout: Rollout) -> Batch:
        """The rollout's team steps [T * E, N, ...] (E this device's env slots) with their
        advantages and value targets."""
        advantages, targets = generalised_advantages(
            rollout.reward, rollout.value, rollout.next_value, rollout.terminated,
            rollout.done, self.agent.config.gamma, self.agent.config.gae_lambda)
        team_steps = self.rollout_length * self.local_num_envs

        def flat(x):
            return x.reshape((team_steps,) + x.shape[2:])

        return Batch(obs=flat(rollout.obs), u=flat(rollout.u),
                     old_log_prob=flat(rollout.log_prob), advantages=flat(advantages),
                     targets=flat(targets))

    def learn(self, agent_state: PPOState, batch: Batch, key: jax.Array):
        """`agent.ppo_epochs` shuffled passes over `batch`, `agent.ppo_minibatches`
        gradient steps each: the new agent state and the `LossMetrics` summed over them.
        With several devices each shuffles its own share (`key` folded with its index)."""
        team_steps = batch.obs.shape[0]
        minibatches = self.agent.config.ppo_minibatches
        size = team_steps // minibatches

        def one_epoch(agent_state, epoch_key):
            order = jax.random.permutation(epoch_key, team_steps)[:size * minibatches]
            shuffled = jax.tree.map(lambda x: x[order].reshape((minibatches, size)
                                                               + x.shape[1:]), batch)
            return jax.lax.scan(self.agent.update, agent_state, shuffled)

        epoch_keys = jax.random.split(device_key(key, self.num_shards),
                                      self.agent.config.ppo_epochs)
        agent_state, metrics = jax.lax.scan(one_epoch, agent_state, epoch_keys)
        return agent_state, jax.tree.map(jnp.sum, metrics)

    def iteration(self, state: PPOTrainState) -> tuple[PPOTrainState, PPOIterationMetrics]:
        """One iteration of collect -> advantages -> learn (PPO's schedules run on the
        optimiser's step count, not on the iteration)."""
        key, collect_key, learn_key = jax.random.split(state.key, 3)
        state, rollout, (episodes, returns, lengths, outcomes) = self.collect(state,
                                                                              collect_key)
        agent_state, losses = self.learn(state.agent, self.batch(rollout), learn_key)
        metrics = PPOIterationMetrics(
            episodes=episodes, return_sum=returns, length_sum=lengths, outcomes=outcomes,
            updates=jnp.int32(self.config.updates_per_iteration),
            policy_loss_sum=losses.policy_loss, value_loss_sum=losses.value_loss,
            entropy_sum=losses.entropy, approx_kl_sum=losses.approx_kl,
            clip_fraction_sum=losses.clip_fraction,
            env_steps=jnp.int32(self.num_envs * self.rollout_length))
        return state.replace(agent=agent_state, key=key,
                             iteration=state.iteration + 1), metrics

    def run_iterations(self, state: PPOTrainState, num_iterations: int,
                       first_iteration: jax.Array | int | None = None):
        """`num_iterations` iterations in one `lax.scan`; metrics stacked [num_iterations]
        (`first_iteration` unused: no schedule of PPO's branches on the iteration)."""
        del first_iteration
        return jax.lax.scan(lambda s, _: self.iteration(s), state, None, num_iterations)

    def greedy_outcomes(self, actor_params, key: jax.Array, num_episodes: int) -> jax.Array:
        """Outcome codes [num_episodes] of noise-free episodes of the actor (its clipped
        mean), split over a sharded run's devices (`episodes.greedy_outcomes`)."""
        return greedy_outcomes(self.env, lambda obs: self.agent.act(actor_params, obs),
                               self.env_params, key, num_episodes, self.num_shards)


def _per_uav(flags: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Per-env flags [E] as float32 [E, N], one per UAV."""
    return jnp.broadcast_to(flags[:, None], shape).astype(jnp.float32)


def make_ppo_trainer(config: Config) -> PPOTrainer:
    """Bind env and learner of a validated `Config` of ``agent.kind: ppo``."""
    env_params = config.env.make_params()
    action_scale = (env_params.accel_tangential_max, env_params.accel_normal_max)
    gradient_axis = DATA_AXIS if config.train.num_devices > 1 else None
    return PPOTrainer(config=config, env=make_env(config.env.randomize), env_params=env_params,
                      agent=make_ppo(config.agent, action_scale, config.num_updates,
                                     gradient_axis))
