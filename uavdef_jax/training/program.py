"""The fused training program: rollouts, replay and DDPG updates in one `lax.scan`.

One iteration = act with exploration noise on every env slot for
`steps_per_iteration` cycles -> form (n-step) transitions, stage (optionally
filter by |TD|) and insert them -> `Config.updates_per_iteration` gradient
updates (each with its periodic target update) on every
`Config.iterations_per_update`-th iteration. The first `warmup_iterations` only
collect.

Every schedule runs on global progress, the iteration index over the run's
iterations (the same fraction of env steps whatever `num_envs`), or on the
update index (the same number of updates whatever `num_envs`, since
`train.replay_ratio` fixes it). Both indices are passed down as values that are
not per-seed state, so under `vmap` over seeds every `lax.cond` (warm-up, the
update period, the policy delay, the target refresh) stays a branch and the
branch not taken costs nothing.

`make_train(config)` returns `train(key)`, a pure function that compiles once
and can be vmapped over seeds. `make_trainer(config)` exposes the pieces
(`init`, `iteration`, `run_iterations`) that the chunked CLI runner drives.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from flax import struct
from jax.sharding import PartitionSpec as P

from uavdef_jax.agents.ddpg import (
    DDPG,
    DDPGState,
    UpdateMetrics,
    actor_updates,
    ar1_step,
    average_decay,
    exploration_scales,
    make_ddpg,
    noise_multiplier,
    perturb_action,
)
from uavdef_jax.config import Config
from uavdef_jax.devices import DATA_AXIS, device_mesh
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.randomize import RandomizedEnv, RandomizedState, make_env
from uavdef_jax.env.state import EnvState
from uavdef_jax.replay import (
    Replay,
    ReplayState,
    Transition,
    make_prioritised_replay,
    make_uniform_replay,
    select_by_priority,
)
from uavdef_jax.training.episodes import ended_episode_sums, greedy_outcomes
from uavdef_jax.training.neighbours import with_neighbour_context
from uavdef_jax.training.nstep import Step, n_step_transition, one_step_transition, push
from uavdef_jax.training.ppo_program import PPOIterationMetrics, PPOTrainer, make_ppo_trainer
from uavdef_jax.training.sharding import (
    device_key,
    device_layout,
    device_view,
    local_slice,
    local_view,
    state_specs,
)


class UpdateKeys(NamedTuple):
    """The independent keys of one gradient update, split from its key."""

    sample: jax.Array  # the replay sample (the sum-tree draws, or the uniform indices)
    target_noise: jax.Array  # target policy smoothing (TD3)


def update_keys(key: jax.Array) -> UpdateKeys:
    """Split an update's key once into its named streams: no two draws share bits."""
    return UpdateKeys(*jax.random.split(key))


@struct.dataclass
class TrainState:
    """Everything the next iteration depends on (all of it goes into a checkpoint)."""

    agent: DDPGState
    replay: ReplayState
    env_state: EnvState | RandomizedState  # leaves [num_envs, ...] (with the drawn params)
    obs: jax.Array  # [num_envs, num_uavs, obs_dim]
    episode_return: jax.Array  # [num_envs] running team return (mean over UAVs) of each episode
    key: jax.Array  # PRNG key of the next iteration
    iteration: jax.Array  # [] int32, iterations done
    noise: jax.Array  # [num_envs, num_uavs, 2] unit AR(1) exploration noise
    window: Step | None = None  # the last n_step env steps [n, num_envs, num_uavs, ...] (n > 1)


class IterationMetrics(NamedTuple):
    """Sums over one iteration (the runner aggregates several)."""

    episodes: jax.Array  # [] int32, episodes that ended
    return_sum: jax.Array  # [] float32, sum of their team returns
    length_sum: jax.Array  # [] int32, sum of their lengths in cycles
    outcomes: jax.Array  # [2, 5] int32, ended episodes by guidance law x outcome code
    updates: jax.Array  # [] int32, gradient updates done
    critic_loss_sum: jax.Array  # [] float32, summed over updates
    actor_loss_sum: jax.Array  # [] float32
    q_sum: jax.Array  # [] float32, batch-mean Q summed over updates
    noise_sigma: jax.Array  # [] float32, mean exploration std over env slots (action bounds)
    env_steps: jax.Array  # [] int32, env steps collected (num_envs * steps_per_iteration)


@struct.dataclass
class Trainer:
    """The bound components of a run and the pure functions over `TrainState`."""

    config: Config = struct.field(pytree_node=False)
    env: UAVDefenseEnv | RandomizedEnv = struct.field(pytree_node=False)
    env_params: EnvParams
    agent: DDPG = struct.field(pytree_node=False)
    replay: Replay = struct.field(pytree_node=False)

    @property
    def num_shards(self) -> int:
        """Devices the run is split over (`train.num_devices`)."""
        return self.config.train.num_devices

    @property
    def local_num_envs(self) -> int:
        """Env slots of one device: num_envs / num_devices."""
        return self.config.train.num_envs // self.num_shards

    def init(self, key: jax.Array) -> TrainState:
        """Fresh networks, an empty buffer and `num_envs` freshly reset episodes.

        With `num_devices` D > 1 the state is in the device layout of
        `uavdef_jax.training.sharding`: the env slots, the noise, the n-step
        window and the buffer gain a leading axis of D, the device's share (the
        same episodes as on one device, split in order; an empty buffer of
        capacity / D each).
        """
        agent_key, reset_key, next_key = jax.random.split(key, 3)
        num_envs = self.config.train.num_envs
        obs, env_state = jax.vmap(self.env.reset, (0, None))(
            jax.random.split(reset_key, num_envs), self.env_params)
        obs_dim = self.env_params.observation_dim
        example = Transition(
            obs=jnp.zeros((obs_dim,), jnp.float32),
            action=jnp.zeros((2,), jnp.float32),
            reward=jnp.zeros((), jnp.float32),
            next_obs=jnp.zeros((obs_dim,), jnp.float32),
            discount=jnp.zeros((), jnp.float32),
        )
        slots = self.agent.num_neighbours
        if slots:
            example = example._replace(
                neighbour_action=jnp.zeros((slots, 2), jnp.float32),
                next_neighbour_obs=jnp.zeros((slots, obs_dim), jnp.float32))
        n_step = self.config.agent.n_step
        window = None
        if n_step > 1:
            shape = (n_step, num_envs, self.env_params.num_uavs)
            window = Step(obs=jnp.zeros(shape + (obs_dim,), jnp.float32),
                          action=jnp.zeros(shape + (2,), jnp.float32),
                          reward=jnp.zeros(shape, jnp.float32),
                          next_obs=jnp.zeros(shape + (obs_dim,), jnp.float32),
                          terminated=jnp.zeros(shape, jnp.float32),
                          done=jnp.zeros(shape, jnp.float32))
        noise = jnp.zeros((num_envs, self.env_params.num_uavs, 2), jnp.float32)
        state = TrainState(
            agent=self.agent.init(agent_key, obs_dim),
            replay=self.replay.init(example),
            env_state=env_state,
            obs=obs,
            episode_return=jnp.zeros((num_envs,), jnp.float32),
            key=next_key,
            iteration=jnp.zeros((), jnp.int32),
            window=window,
            noise=noise,
        )
        return device_layout(state, self.num_shards)

    def exploration_sigma(self, iteration: jax.Array) -> jax.Array:
        """Noise std of every env slot [num_envs] at `iteration`, in units of the action bounds."""
        agent = self.config.agent
        scales = exploration_scales(self.config.train.num_envs, agent.noise_sigma_min,
                                    agent.noise_sigma_max)
        return scales * noise_multiplier(self.progress(iteration), agent.noise_final_fraction)

    def local_exploration_sigma(self, iteration: jax.Array) -> jax.Array:
        """This device's slice [local_num_envs] of `exploration_sigma` (all of it on one
        device; inside `shard_map` the slots of device d are d * E/D ... (d + 1) * E/D - 1)."""
        return local_slice(self.exploration_sigma(iteration), self.num_shards)

    def progress(self, iteration: jax.Array) -> jax.Array:
        """Fraction of the run's env steps collected before `iteration`, in [0, 1]."""
        return jnp.asarray(iteration, jnp.float32) / self.config.num_iterations

    def collect(self, state: TrainState, key: jax.Array, iteration: jax.Array):
        """Run `steps_per_iteration` noisy cycles on every env slot.

        Returns the advanced state and (transitions [T, E, N, ...], episode
        metrics summed over the cycles). With `n_step` n > 1 the transition of
        a cycle is the n-step one that starts n - 1 cycles earlier. The first
        n - 1 cycles of a run, whose windows are not yet full, store their own
        1-step transitions; the steps they start are stored again, as n-step
        transitions, once the window fills (so each of those steps is stored
        twice, every later one once). The unit exploration noise advances as an
        AR(1) process carried in `state.noise` (`noise_correlation` 0: white noise,
        the draws of `add_exploration_noise`).
        With `critic_neighbour_actions` each transition also carries its
        neighbours' actions and next observations (`with_neighbour_context`).
        """
        all_envs = self.config.train.num_envs
        steps_per_iteration = self.config.train.steps_per_iteration
        gamma = self.agent.config.gamma
        n_step = self.agent.config.n_step
        step = jax.vmap(self.env.step, (0, 0, 0, None))
        sigma = self.local_exploration_sigma(iteration)
        correlation = self.agent.config.noise_correlation

        def one_cycle(carry, inputs):
            env_state, obs, episode_return, window, noise = carry
            cycle_key, cycle = inputs
            noise_key, step_key = jax.random.split(cycle_key)
            greedy = self.agent.act(state.agent.actor_params, obs)
            innovation = jax.random.normal(noise_key, (all_envs,) + noise.shape[1:],
                                           noise.dtype)
            noise = ar1_step(noise, local_slice(innovation, self.num_shards), correlation)
            action = perturb_action(greedy, noise, sigma[:, None], self.agent.action_scale)
            next_obs, env_state, reward, terminated, truncated, info = step(
                local_slice(jax.random.split(step_key, all_envs), self.num_shards), env_state,
                action, self.env_params)
            done = terminated | truncated
            new_step = Step(obs=obs, action=action, reward=reward,
                            next_obs=info["final_observation"],
                            terminated=_per_uav(terminated, reward.shape),
                            done=_per_uav(done, reward.shape))
            transition = one_step_transition(new_step, gamma)
            if window is not None:
                window = push(window, new_step)
                full = cycle >= n_step - 1
                transition = jax.tree.map(lambda a, b: jnp.where(full, a, b),
                                          n_step_transition(window, gamma), transition)
            if self.agent.num_neighbours:
                transition = jax.vmap(with_neighbour_context, (0, None))(
                    transition, self.agent.num_neighbours)
            episode_return = episode_return + jnp.mean(reward, axis=-1)
            metrics = ended_episode_sums(done, episode_return, info)
            episode_return = jnp.where(done, 0.0, episode_return)
            return (env_state, next_obs, episode_return, window, noise), (transition, metrics)

        keys = jax.random.split(key, steps_per_iteration)
        cycles = iteration * steps_per_iteration + jnp.arange(steps_per_iteration)
        carry = (state.env_state, state.obs, state.episode_return, state.window, state.noise)
        (env_state, obs, episode_return, window, noise), (transitions, metrics) = (
            jax.lax.scan(one_cycle, carry, (keys, cycles)))
        state = state.replace(env_state=env_state, obs=obs, episode_return=episode_return,
                              window=window, noise=noise)
        return state, transitions, (*jax.tree.map(lambda m: jnp.sum(m, axis=0), metrics),
                                    jnp.mean(sigma))

    def store(self, agent_state: DDPGState, replay_state: ReplayState,
              transitions: Transition, key: jax.Array) -> ReplayState:
        """Insert an iteration's transitions, through the staging filter if enabled.

        The staging filter (Algorithm 1, lines 11-16) scores every staged
        transition by |TD| under the current critic and keeps a fixed fraction,
        drawn without replacement with P proportional to priority^alpha; the
        kept ones enter with those priorities, the rest are dropped.
        """
        config = self.config.replay
        flat = jax.tree.map(lambda x: x.reshape((-1,) + x.shape[3:]), transitions)
        if not config.staging:
            return self.replay.add(replay_state, flat)
        priorities = jnp.abs(self.agent.td_errors(agent_state, flat)) + config.priority_eps
        kept = select_by_priority(key, priorities, self.replay.add_batch_size, config.alpha)
        return self.replay.add(replay_state, jax.tree.map(lambda x: x[kept], flat),
                               priorities[kept])

    def learn(self, agent_state: DDPGState, replay_state: ReplayState, key: jax.Array,
              beta: jax.Array, first_update: jax.Array):
        """`updates_per_iteration` (prioritised) DDPG updates with priority refresh.

        `first_update` is the run's index of the first of them (unbatched).
        """
        eps = self.config.replay.priority_eps
        num_updates = self.config.updates_per_iteration

        def one_update(carry, inputs):
            agent_state, replay_state = carry
            update_key, update_index = inputs
            keys = update_keys(update_key)
            sample = self.replay.sample(replay_state, keys.sample, beta)
            agent_state, td, metrics = self.agent.update(
                agent_state, sample.experience, sample.weights, keys.target_noise, update_index)
            replay_state = self.replay.update_priorities(replay_state, sample.indices,
                                                         jnp.abs(td) + eps)
            return (agent_state, replay_state), metrics

        inputs = (jax.random.split(key, num_updates), first_update + jnp.arange(num_updates))
        (agent_state, replay_state), metrics = jax.lax.scan(
            one_update, (agent_state, replay_state), inputs)
        return agent_state, replay_state, jax.tree.map(jnp.sum, metrics)

    def first_update(self, iteration: jax.Array) -> jax.Array:
        """The run's index of the first update of learning iteration `iteration`."""
        since_warmup = iteration - self.config.warmup_iterations
        return (since_warmup // self.config.iterations_per_update) * (
            self.config.updates_per_iteration)

    def beta(self, iteration: jax.Array) -> jax.Array:
        """Importance-sampling exponent, linear from beta_start to beta_end over the run."""
        config = self.config.replay
        progress = jnp.minimum(iteration / max(self.config.num_iterations - 1, 1), 1.0)
        return config.beta_start + (config.beta_end - config.beta_start) * progress

    def iteration(self, state: TrainState,
                  index: jax.Array | None = None) -> tuple[TrainState, IterationMetrics]:
        """One iteration of collect -> store -> (on learning iterations) learn.

        `index` is the iteration's index in the run (default `state.iteration`);
        pass it unbatched under `vmap` so that the warm-up and update-period
        branches stay branches.
        """
        index = state.iteration if index is None else jnp.asarray(index, jnp.int32)
        key, collect_key, store_key, learn_key = jax.random.split(state.key, 4)
        state, transitions, (episodes, returns, lengths, outcomes, sigma) = self.collect(
            state, collect_key, index)
        replay_state = self.store(state.agent, state.replay, transitions,
                                  device_key(store_key, self.num_shards))
        num_updates = self.config.updates_per_iteration
        zero = jnp.zeros((), jnp.float32)
        since_warmup = index - self.config.warmup_iterations
        period = self.config.iterations_per_update

        def learn(operands):
            agent_state, replay_state = operands
            agent_state, replay_state, metrics = self.learn(
                agent_state, replay_state, device_key(learn_key, self.num_shards),
                self.beta(index), self.first_update(index))
            return agent_state, replay_state, metrics, jnp.int32(num_updates)

        def skip(operands):
            agent_state, replay_state = operands
            return agent_state, replay_state, UpdateMetrics(zero, zero, zero), jnp.int32(0)

        learning = (since_warmup >= 0) & (since_warmup % period == 0)
        if num_updates:
            agent_state, replay_state, (critic_loss, actor_loss, q), updates = jax.lax.cond(
                learning, learn, skip, (state.agent, replay_state))
        else:
            agent_state, updates = state.agent, 0
            critic_loss, actor_loss, q = UpdateMetrics(zero, zero, zero)
        metrics = IterationMetrics(
            episodes=episodes,
            return_sum=returns,
            length_sum=lengths,
            outcomes=outcomes,
            updates=jnp.int32(updates),
            critic_loss_sum=critic_loss,
            actor_loss_sum=actor_loss,
            q_sum=q,
            noise_sigma=sigma,
            env_steps=jnp.int32(self.config.train.num_envs * self.config.train.steps_per_iteration),
        )
        state = state.replace(agent=agent_state, replay=replay_state, key=key,
                              iteration=state.iteration + 1)
        return state, metrics

    def schedules(self, fraction: float) -> dict[str, float]:
        """Every schedule's value once `fraction` of the run's env steps are collected.

        The values depend on the fraction and on the recipe, not on `num_envs`
        (up to the rounding of iterations): exploration (the multiplier and the
        slots' mean scale), the learning rates, the policy-average decay, the
        PER exponent and whether learning has started.
        """
        config, agent = self.config, self.config.agent
        iteration = round(fraction * config.num_iterations)
        updates = config.updates_before(iteration)
        return {
            "updates_fraction": updates / max(config.num_updates, 1),
            "noise_multiplier": float(noise_multiplier(self.progress(iteration),
                                                       agent.noise_final_fraction)),
            "noise_mean_sigma": float(jnp.mean(self.exploration_sigma(iteration))),
            "critic_lr": float(self.agent.critic_lr_schedule(updates)),
            "actor_lr": float(self.agent.actor_lr_schedule(
                actor_updates(updates, agent.policy_delay))),
            "policy_average_decay": float(average_decay(updates, agent.policy_average)),
            "per_beta": float(self.beta(iteration)),
            "learning": float(iteration >= config.warmup_iterations),
        }

    def greedy_outcomes(self, actor_params, key: jax.Array, num_episodes: int):
        """Outcome codes [num_episodes] of noise-free episodes of the actor (one per slot,
        split over a sharded run's devices: `episodes.greedy_outcomes`)."""
        return greedy_outcomes(self.env, lambda obs: self.agent.act(actor_params, obs),
                               self.env_params, key, num_episodes, self.num_shards)

    def run_iterations(self, state: TrainState, num_iterations: int,
                       first_iteration: jax.Array | int | None = None):
        """`num_iterations` iterations in one `lax.scan`; metrics stacked [num_iterations].

        The run's position is `state.iteration`. Under `vmap` over seeds pass it
        as `first_iteration` too, unbatched (every member is at the same
        iteration), so that the schedules' branches stay branches;
        `iterations_program` does so itself.
        """
        if first_iteration is None:
            first_iteration = state.iteration
        indices = jnp.asarray(first_iteration, jnp.int32) + jnp.arange(num_iterations,
                                                                        dtype=jnp.int32)
        return jax.lax.scan(self.iteration, state, indices)


def _per_uav(flags: jax.Array, shape: tuple[int, ...]) -> jax.Array:
    """Per-env flags [E] as float32 [E, N], one per UAV."""
    return jnp.broadcast_to(flags[:, None], shape).astype(jnp.float32)


def make_replay(config: Config) -> Replay:
    """The replay buffer of `config.replay`: one device's share of it (capacity, the
    transitions added per iteration and the batch, each / `train.num_devices`)."""
    replay, devices = config.replay, config.train.num_devices
    sizes = dict(capacity=replay.capacity // devices,
                 add_batch_size=config.transitions_added_per_iteration // devices,
                 sample_batch_size=replay.batch_size // devices)
    if replay.kind == "uniform":
        return make_uniform_replay(**sizes)
    return make_prioritised_replay(**sizes, alpha=replay.alpha, mu=replay.mu, b=replay.b)


def make_trainer(config: Config) -> Trainer | PPOTrainer:
    """Bind env, agent and replay of a validated `Config`: a `Trainer` (DDPG), or a
    `PPOTrainer` for ``agent.kind: ppo``, whose functions the runner calls alike."""
    if config.on_policy:
        return make_ppo_trainer(config)
    env_params = config.env.make_params()
    action_scale = (env_params.accel_tangential_max, env_params.accel_normal_max)
    return Trainer(
        config=config,
        env=make_env(config.env.randomize),
        env_params=env_params,
        agent=make_ddpg(config.agent, action_scale, config.num_updates,
                        env_params.num_neighbours,
                        gradient_axis=DATA_AXIS if config.train.num_devices > 1 else None),
        replay=make_replay(config),
    )


# Per-device sums that add up over the devices; the update and env-step counts are
# already global, and every other metric is a mean over an equal share.
DEVICE_TOTALS = ("episodes", "return_sum", "length_sum", "outcomes")
GLOBAL_COUNTS = ("updates", "env_steps")


def all_devices_metrics(metrics: IterationMetrics | PPOIterationMetrics):
    """Inside `shard_map`: one device's metrics -> the whole run's (the same on every device).

    Episode counts and sums add up over the devices; the losses, Q, the noise scale and
    PPO's diagnostics are means over equal shares, so their mean over the devices is the
    global one; the update and env-step counts are already global.
    """
    def whole_run(name, value):
        if name in GLOBAL_COUNTS:
            return value
        if name in DEVICE_TOTALS:
            return jax.lax.psum(value, DATA_AXIS)
        return jax.lax.pmean(value, DATA_AXIS)

    return type(metrics)(*(whole_run(name, value)
                           for name, value in zip(metrics._fields, metrics, strict=True)))


def iterations_program(build_trainer: Callable[[Any], Trainer], num_devices: int,
                       batched: bool):
    """`run(values, state, num_iterations) -> (state, stacked metrics)`.

    Traceable (jit it with `num_iterations` static). The run continues from
    `state.iteration` (with `batched`, member 0's: the members advance
    together), passed down unbatched. `build_trainer(values)` makes the
    trainer inside the trace, from the (possibly traced) `values`. With
    `batched`, `values` and `state` carry a leading member axis (vmapped).
    With `num_devices` D > 1 the state is in the device layout and the run is
    one `shard_map` over the first D devices (`uavdef_jax.training.sharding`).
    """
    def run(values, state, num_iterations: int):
        first_iteration = state.iteration[0] if batched else state.iteration
        def on_device(values, state, first_iteration):
            trainer = build_trainer(values)
            if num_devices > 1:
                state = local_view(state)
            state, metrics = trainer.run_iterations(state, num_iterations, first_iteration)
            if num_devices > 1:
                state, metrics = device_view(state), all_devices_metrics(metrics)
            return state, metrics

        if batched:
            on_device = jax.vmap(on_device, (0, 0, None))
        if num_devices > 1:
            specs = state_specs(state, batched)
            on_device = jax.shard_map(on_device, mesh=device_mesh(num_devices),
                                      in_specs=(P(), specs, P()), out_specs=(specs, P()),
                                      check_vma=False)
        return on_device(values, state, first_iteration)

    return run


def make_train(config: Config) -> Callable[[jax.Array], tuple[TrainState, IterationMetrics]]:
    """`train(key) -> (final TrainState, IterationMetrics stacked [num_iterations])`
    (for ``agent.kind: ppo``, PPO's `PPOTrainState` and `PPOIterationMetrics`).

    Pure and compiled as one program: `jax.jit(make_train(config))(key)`, or
    `jax.jit(jax.vmap(make_train(config)))(keys)` for several seeds at once
    (one device). With `train.num_devices` > 1 the state comes back in the
    device layout (`uavdef_jax.training.sharding`).
    """
    trainer = make_trainer(config)
    run = iterations_program(lambda _: trainer, config.train.num_devices, batched=False)

    def train(key: jax.Array):
        return run((), trainer.init(key), config.num_iterations)

    return train
