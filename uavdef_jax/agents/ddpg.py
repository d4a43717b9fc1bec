"""DDPG with parameter sharing (MODEL.md): losses, updates and exploration.

Every UAV's transition is its own sample; one actor and one critic serve the
whole swarm. TD3's stabilisers are options of the same learner (`AgentConfig`):
twin critics with clipped double Q, a delayed actor, target policy smoothing;
so are a moving average of the actor as the evaluated policy and a critic that
also reads the actions of the UAV's neighbours. The pieces are
small pure functions so that each can be tested against hand-computed values;
`make_ddpg` binds them to a config.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from uavdef_jax.agents.networks import Actor, Critic
from uavdef_jax.config import AgentConfig
from uavdef_jax.replay import Transition
from uavdef_jax.tracing import is_concrete

Params = Any
HL_GAUSS_SIGMA_PER_BIN = 0.75  # label std in bin widths (the HL-Gauss paper's choice)


@struct.dataclass
class DDPGState:
    """Networks and optimiser states of one learner."""

    actor_params: Params
    critic_params: Params
    target_actor_params: Params
    target_critic_params: Params
    actor_opt_state: optax.OptState
    critic_opt_state: optax.OptState
    update_count: jax.Array  # [] int32, gradient updates done
    averaged_actor_params: Params  # moving average of the actor (`policy_average`)


class UpdateMetrics(NamedTuple):
    """Scalars of one gradient update."""

    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array  # mean Q(s, a) of the sampled batch (eval critic, before the update)


def td_target(reward, discount, next_q, reward_scale):
    """y = reward_scale * r + discount * Q_T(s', mu_T(s')).

    `discount` is gamma^m for a transition of m env steps, 0 after a
    termination; a truncated (timeout) transition keeps gamma^m and
    bootstraps from the pre-reset observation.
    """
    return reward_scale * reward + discount * next_q


def weighted_squared_td(q, target, weights):
    """Critic loss mean(w * (y - Q)^2) and the TD errors y - Q (importance weights w)."""
    td = target - q
    return jnp.mean(weights * jnp.square(td)), td


def hl_gauss_probs(target, v_min: float, v_max: float, num_bins: int, sigma: float):
    """Histogram [..., num_bins] of N(target, sigma^2) over equal bins of [v_min, v_max].

    The HL-Gauss label of a scalar target (Farebrother et al. 2024, "Stop
    Regressing"): the Gaussian's mass in each bin, renormalised to the range.
    """
    edges = jnp.linspace(v_min, v_max, num_bins + 1)
    cdf = jax.scipy.special.erf((edges - target[..., None]) / (jnp.sqrt(2.0) * sigma))
    return (cdf[..., 1:] - cdf[..., :-1]) / (cdf[..., -1:] - cdf[..., :1])


def bin_centres(v_min: float, v_max: float, num_bins: int) -> jax.Array:
    """Centres [num_bins] of the equal bins of [v_min, v_max]."""
    width = (v_max - v_min) / num_bins
    return v_min + width * (jnp.arange(num_bins, dtype=jnp.float32) + 0.5)


def soft_update(target_params: Params, online_params: Params, sliding_factor: float) -> Params:
    """theta_T <- k theta_T + (1 - k) theta_E (MODEL.md; k = 0.2 in the paper)."""
    return jax.tree.map(lambda t, e: sliding_factor * t + (1.0 - sliding_factor) * e,
                        target_params, online_params)


def exploration_scales(num_envs: int, sigma_min: float, sigma_max: float) -> jax.Array:
    """Per-slot noise std [num_envs], evenly spaced from sigma_min to sigma_max (max if one)."""
    if num_envs == 1:
        return jnp.full((1,), sigma_max, jnp.float32)
    return jnp.linspace(sigma_min, sigma_max, num_envs, dtype=jnp.float32)


def noise_multiplier(progress, final_fraction: float):
    """Factor on every slot's noise std: 1 at progress 0, linear to `final_fraction` at 1."""
    progress = jnp.clip(progress, 0.0, 1.0)
    return 1.0 - (1.0 - final_fraction) * progress


def average_decay(update_index, decay: float):
    """Decay of the policy average at update t: min(decay, (1 + t) / (10 + t))."""
    t = jnp.asarray(update_index, jnp.float32)
    return jnp.minimum(decay, (1.0 + t) / (10.0 + t))


def add_exploration_noise(key, action, sigma, action_scale):
    """action + N(0, (sigma * action_scale)^2) per component, clipped to +-action_scale.

    action: [..., 2] physical units; sigma (units of the action bounds)
    broadcasts against action[..., 0] (one std per UAV or env).
    """
    unit_noise = jax.random.normal(key, action.shape, action.dtype)
    return perturb_action(action, unit_noise, sigma, action_scale)


def perturb_action(action, unit_noise, sigma, action_scale):
    """action + unit_noise * sigma * action_scale, clipped to +-action_scale.

    unit_noise: [..., 2] with unit std; sigma as in `add_exploration_noise`.
    """
    bound = jnp.asarray(action_scale, action.dtype)
    return jnp.clip(action + unit_noise * sigma[..., None] * bound, -bound, bound)


def correlated_noise(key, previous, correlation: float):
    """Next value of a unit-variance AR(1) process: rho * previous + sqrt(1 - rho^2) * N(0, 1).

    previous: any shape. Started from zeros or from N(0, 1), every value keeps
    std at most 1; the correlation time is dt / (1 - rho) (rho = 0: white noise,
    the same draws as `add_exploration_noise` with the same key). `correlation`
    may be traced (a sweep); a concrete 0 returns the draws themselves.
    """
    return ar1_step(previous, jax.random.normal(key, previous.shape, previous.dtype),
                    correlation)


def ar1_step(previous, innovation, correlation: float):
    """rho * previous + sqrt(1 - rho^2) * innovation (`correlated_noise` with given
    N(0, 1) draws, of the shape of `previous`); a concrete rho = 0 returns `innovation`."""
    if is_concrete(correlation) and correlation == 0:
        return innovation
    return correlation * previous + jnp.sqrt(1.0 - correlation**2) * innovation


def learning_rate_schedule(learning_rate: float, num_updates: int = 0,
                           lr_final_fraction: float = 1.0):
    """Learning rate as a function of the optimiser's step count.

    With `num_updates` > 0 it goes linearly to `lr_final_fraction` of
    `learning_rate` over `num_updates` steps: the last of them (and any after
    it) uses the final rate (a fraction of 1 keeps it constant). Otherwise it
    is the constant `learning_rate`. Both values may be traced (a sweep).
    """
    if num_updates > 0:
        return optax.linear_schedule(learning_rate, learning_rate * lr_final_fraction,
                                     max(num_updates - 1, 1))
    return optax.constant_schedule(learning_rate)


def make_optimizer(name: str, learning_rate: float, max_grad_norm: float,
                   num_updates: int = 0, lr_final_fraction: float = 1.0):
    """RMSProp (the paper's), Adam or SGD, after a global-norm clip (none if 0).

    The learning rate follows `learning_rate_schedule(learning_rate,
    num_updates, lr_final_fraction)`.
    """
    return _optimizer(name, learning_rate_schedule(learning_rate, num_updates,
                                                   lr_final_fraction), max_grad_norm)


def _optimizer(name: str, schedule: optax.Schedule, max_grad_norm: float):
    """The optimiser `name` after `clip_gradients(max_grad_norm)`."""
    return optax.chain(clip_gradients(max_grad_norm), base_optimizer(name, schedule))


def base_optimizer(name: str, schedule: optax.Schedule) -> optax.GradientTransformation:
    """RMSProp, Adam or SGD with the learning rate `schedule`."""
    return {"rmsprop": optax.rmsprop, "adam": optax.adam, "sgd": optax.sgd}[name](schedule)


def clip_gradients(max_grad_norm: float) -> optax.GradientTransformation:
    """`clip_by_global_norm`; a norm of 0 (which may be traced) clips nothing, so that a
    sweep can vary it in one program."""
    if is_concrete(max_grad_norm):
        max_norm = max_grad_norm if max_grad_norm > 0 else float("inf")
    else:
        max_norm = jnp.where(max_grad_norm > 0, max_grad_norm, jnp.inf)
    return optax.clip_by_global_norm(max_norm)


@struct.dataclass
class DDPG:
    """A DDPG learner bound to a config: pure functions over `DDPGState`."""

    config: AgentConfig = struct.field(pytree_node=False)
    action_scale: tuple[float, float] = struct.field(pytree_node=False)
    actor: Actor = struct.field(pytree_node=False)
    critic: Critic = struct.field(pytree_node=False)
    actor_optimizer: optax.GradientTransformation = struct.field(pytree_node=False)
    critic_optimizer: optax.GradientTransformation = struct.field(pytree_node=False)
    actor_lr_schedule: optax.Schedule = struct.field(pytree_node=False)  # of actor steps
    critic_lr_schedule: optax.Schedule = struct.field(pytree_node=False)  # of updates
    num_neighbours: int = struct.field(pytree_node=False, default=0)  # actions the critic adds
    # Mesh axis over which gradients are averaged (data-parallel learning inside
    # `shard_map`), or None on one device.
    gradient_axis: str | None = struct.field(pytree_node=False, default=None)

    def init(self, key: jax.Array, obs_dim: int) -> DDPGState:
        """Fresh networks; targets start equal to (copies of) the eval networks.

        With `twin_critics` the critic parameters carry a leading axis of 2.
        """
        actor_key, critic_key = jax.random.split(key)
        obs = jnp.zeros((obs_dim,), jnp.float32)
        action = jnp.zeros((2,), jnp.float32)
        neighbour_action = self._example_neighbour_action()
        actor_params = self.actor.init(actor_key, obs)
        if self.config.twin_critics:
            critic_params = jax.vmap(self.critic.init, (0, None, None, None))(
                jax.random.split(critic_key), obs, action, neighbour_action)
        else:
            critic_params = self.critic.init(critic_key, obs, action, neighbour_action)
        return DDPGState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=jax.tree.map(jnp.copy, actor_params),
            target_critic_params=jax.tree.map(jnp.copy, critic_params),
            actor_opt_state=self.actor_optimizer.init(actor_params),
            critic_opt_state=self.critic_optimizer.init(critic_params),
            update_count=jnp.zeros((), jnp.int32),
            averaged_actor_params=jax.tree.map(jnp.copy, actor_params),
        )

    def _example_neighbour_action(self) -> jax.Array | None:
        """Zeros [num_neighbours, 2] for the critic's neighbour actions, or None without them."""
        if not self.num_neighbours:
            return None
        return jnp.zeros((self.num_neighbours, 2), jnp.float32)

    def policy_params(self, state: DDPGState) -> Params:
        """The actor parameters to evaluate and ship: the moving average of the actor.

        With `policy_average` 0 the average's decay is 0, so it equals the online
        actor after every update.
        """
        return state.averaged_actor_params

    def act(self, actor_params: Params, obs: jax.Array) -> jax.Array:
        """Greedy action [..., 2] in physical units for observations [..., obs_dim]."""
        return self.actor.apply(actor_params, obs)

    def q_value(self, critic_params: Params, obs: jax.Array, action: jax.Array,
                neighbour_action: jax.Array | None = None) -> jax.Array:
        """Q(s, a) [...] for a physical action (normalised by the bounds inside).

        With twin critics this is the first critic's value, the one the actor follows.
        `neighbour_action` [..., k, 2] (physical units, zeros for empty slots) is
        required exactly when the critic reads the neighbours' actions.
        """
        return self.critic_values(critic_params, obs, action, neighbour_action)[0]

    def critic_outputs(self, critic_params: Params, obs: jax.Array, action: jax.Array,
                       neighbour_action: jax.Array | None = None) -> jax.Array:
        """Raw outputs of every critic: Q [num_critics, ...], or bin logits [..., bins]."""
        if (neighbour_action is None) != (self.num_neighbours == 0):
            raise ValueError(
                f"this critic reads {self.num_neighbours} neighbour actions; got "
                f"{'none' if neighbour_action is None else neighbour_action.shape}")
        scale = jnp.asarray(self.action_scale)
        normalised = action / scale
        if neighbour_action is not None:
            neighbour_action = neighbour_action / scale
        if self.config.twin_critics:
            return jax.vmap(self.critic.apply, (0, None, None, None))(
                critic_params, obs, normalised, neighbour_action)
        return self.critic.apply(critic_params, obs, normalised, neighbour_action)[None]

    def critic_values(self, critic_params: Params, obs: jax.Array, action: jax.Array,
                      neighbour_action: jax.Array | None = None) -> jax.Array:
        """Q of every critic [num_critics, ...] (num_critics is 2 with twin critics, else 1).

        A histogram critic's Q is the mean of its bin distribution.
        """
        outputs = self.critic_outputs(critic_params, obs, action, neighbour_action)
        return self._histogram_mean(outputs) if self.config.critic_bins else outputs

    def _histogram_mean(self, logits: jax.Array) -> jax.Array:
        """Mean [...] of the bin distribution softmax(logits [..., bins]) over the bin centres."""
        config = self.config
        centres = bin_centres(config.critic_v_min, config.critic_v_max, config.critic_bins)
        return jax.nn.softmax(logits, axis=-1) @ centres

    def td_errors(self, state: DDPGState, batch: Transition) -> jax.Array:
        """y - Q(s, a) with the current eval critic and the target networks."""
        return self._target(state, batch) - self.q_value(
            state.critic_params, batch.obs, batch.action, batch.neighbour_action)

    def _target_action(self, state: DDPGState, obs: jax.Array,
                       noise_key: jax.Array | None) -> jax.Array:
        """The target actor's action at `obs`, smoothed by clipped Gaussian noise (TD3)
        when `noise_key` is given (a `target_noise_sigma` of 0 leaves it as it is)."""
        action = self.act(state.target_actor_params, obs)
        sigma = self.config.target_noise_sigma
        if noise_key is None:
            return action
        scale = jnp.asarray(self.action_scale)
        clip = self.config.target_noise_clip
        noise = jnp.clip(sigma * jax.random.normal(noise_key, action.shape), -clip, clip)
        return jnp.clip(action + noise * scale, -scale, scale)

    def _target(self, state: DDPGState, batch: Transition,
                noise_key: jax.Array | None = None) -> jax.Array:
        """TD target from the (smaller) target Q of the target action.

        With `noise_key` and `target_noise_sigma` > 0 the target action is
        smoothed by clipped Gaussian noise (TD3). A critic of the neighbours'
        actions reads, at next_obs, the target actor's (smoothed) actions at the
        neighbours' next observations, zero for an empty slot (all-zero obs).
        """
        own_key = neighbour_key = noise_key
        if noise_key is not None and self.num_neighbours:
            own_key, neighbour_key = jax.random.split(noise_key)
        next_action = self._target_action(state, batch.next_obs, own_key)
        next_neighbour_action = None
        if self.num_neighbours:
            present = jnp.any(batch.next_neighbour_obs != 0, axis=-1, keepdims=True)
            next_neighbour_action = present * self._target_action(
                state, batch.next_neighbour_obs, neighbour_key)
        next_q = jnp.min(self.critic_values(state.target_critic_params, batch.next_obs,
                                            next_action, next_neighbour_action), axis=0)
        return jax.lax.stop_gradient(td_target(batch.reward, batch.discount, next_q,
                                               self.config.reward_scale))

    def critic_loss(self, critic_params, state, batch, weights, noise_key=None):
        """Sum over critics of mean(w (y - Q)^2), or with `critic_bins` of the HL-Gauss
        cross-entropy mean(w CE(histogram(y), softmax(logits))).

        Returns (loss, (first critic's TD errors y - Q, its Q)).
        """
        target = self._target(state, batch, noise_key)
        if not self.config.critic_bins:
            q = self.critic_values(critic_params, batch.obs, batch.action,
                                   batch.neighbour_action)
            losses, td = jax.vmap(weighted_squared_td, (0, None, None))(q, target, weights)
            return jnp.sum(losses), (td[0], q[0])
        config = self.config
        logits = self.critic_outputs(critic_params, batch.obs, batch.action,
                                     batch.neighbour_action)
        width = (config.critic_v_max - config.critic_v_min) / config.critic_bins
        labels = hl_gauss_probs(jnp.clip(target, config.critic_v_min, config.critic_v_max),
                                config.critic_v_min, config.critic_v_max, config.critic_bins,
                                HL_GAUSS_SIGMA_PER_BIN * width)
        cross_entropy = -jnp.sum(labels * jax.nn.log_softmax(logits, axis=-1), axis=-1)
        q = self._histogram_mean(logits)
        return jnp.sum(jnp.mean(weights * cross_entropy, axis=-1)), (target - q[0], q[0])

    def actor_loss(self, actor_params, critic_params, obs, neighbour_action=None):
        """-mean Q(s, mu(s)) (the deterministic policy gradient) + c mean(u^2).

        A critic of the neighbours' actions reads them as stored (`neighbour_action`).
        u [..., 2] is the actor's raw output and c `actor_preactivation_penalty`:
        the penalty keeps a tanh actor out of saturation, where its gradient
        vanishes and an action stuck at a bound could no longer move. A
        ``clip`` actor's gradient goes through `bounded_action` instead.
        """
        preactivation = self.actor.apply(actor_params, obs, squash=False)
        action = self.actor.squash(preactivation)
        loss = -jnp.mean(self.q_value(critic_params, obs, action, neighbour_action))
        penalty = self.config.actor_preactivation_penalty
        return loss + penalty * jnp.mean(preactivation**2)

    def _actor_step(self, state: DDPGState, critic_params: Params, batch: Transition):
        """(actor loss, new actor params, new actor optimiser state)."""
        actor_loss, actor_grads = jax.value_and_grad(self.actor_loss)(
            state.actor_params, critic_params, batch.obs, batch.neighbour_action)
        actor_grads = self._averaged_over_devices(actor_grads)
        updates, actor_opt_state = self.actor_optimizer.update(
            actor_grads, state.actor_opt_state, state.actor_params)
        return actor_loss, optax.apply_updates(state.actor_params, updates), actor_opt_state

    def _averaged_over_devices(self, grads: Params) -> Params:
        """`grads` averaged over `gradient_axis` (each device's batch is a slice of the
        global one, all of the same size), so every device applies the same step."""
        if self.gradient_axis is None:
            return grads
        return jax.lax.pmean(grads, self.gradient_axis)

    def update(
        self, state: DDPGState, batch: Transition, weights: jax.Array,
        noise_key: jax.Array | None = None, update_index: jax.Array | None = None,
    ) -> tuple[DDPGState, jax.Array, UpdateMetrics]:
        """One gradient step of critic then actor, then the periodic target update.

        With `policy_delay` d > 1 the actor steps only on updates whose index
        is a multiple of d (its loss reads 0 on the others); the targets are
        refreshed after every `target_update_period`-th update. Both choices
        are `lax.cond`s on `update_index` (default `state.update_count`): pass
        the run's update index as an unbatched value and, under `vmap` over
        seeds, the branch not taken is not computed. A `target_update_period`
        traced per member (a sweep) makes the refresh a select: the soft update
        is computed on every update. `noise_key` drives target
        policy smoothing when it is enabled.

        Returns the new state, the TD errors of the batch [B] (for priorities)
        and the update's metrics.
        """
        index = state.update_count if update_index is None else update_index
        (critic_loss, (td, q)), critic_grads = jax.value_and_grad(
            self.critic_loss, has_aux=True)(state.critic_params, state, batch, weights,
                                            noise_key)
        critic_grads = self._averaged_over_devices(critic_grads)
        updates, critic_opt_state = self.critic_optimizer.update(
            critic_grads, state.critic_opt_state, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, updates)

        def actor_step():
            return self._actor_step(state, critic_params, batch)

        if self.config.policy_delay > 1:
            actor_loss, actor_params, actor_opt_state = jax.lax.cond(
                index % self.config.policy_delay == 0, actor_step,
                lambda: (jnp.zeros((), jnp.float32), state.actor_params,
                         state.actor_opt_state))
        else:
            actor_loss, actor_params, actor_opt_state = actor_step()

        k = self.config.target_sliding_factor
        targets = (state.target_actor_params, state.target_critic_params)
        target_actor, target_critic = jax.lax.cond(
            (index + 1) % self.config.target_update_period == 0,
            lambda: (soft_update(targets[0], actor_params, k),
                     soft_update(targets[1], critic_params, k)),
            lambda: targets)
        new_state = DDPGState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=target_actor,
            target_critic_params=target_critic,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            update_count=state.update_count + 1,
            averaged_actor_params=soft_update(
                state.averaged_actor_params, actor_params,
                average_decay(index, self.config.policy_average)),
        )
        return new_state, td, UpdateMetrics(critic_loss, actor_loss, jnp.mean(q))


def actor_updates(num_updates: int, policy_delay: int) -> int:
    """Actor steps among `num_updates` updates: those whose index is a multiple of the delay."""
    return -(-num_updates // policy_delay)


def make_ddpg(config: AgentConfig, action_scale: tuple[float, float],
              num_updates: int = 0, num_neighbours: int = 0,
              gradient_axis: str | None = None) -> DDPG:
    """Bind the networks and optimisers of `config`.

    Args:
        config: the agent section of a config.
        action_scale: (a_par_max, a_perp_max), the action bounds in units/s^2.
        num_updates: updates of the run. The critic's learning rate decays over
            them, the actor's over its own steps, ceil(num_updates / policy_delay),
            so that both reach `lr_final_fraction` at the end of the run.
        num_neighbours: the env's neighbour slots k. With
            `critic_neighbour_actions` the critic reads their k actions (k >= 1
            needed); otherwise unused.
        gradient_axis: average the gradients over this mesh axis (`jax.lax.pmean`),
            for a learner whose batch is split over devices inside `shard_map`.
    """
    if config.critic_neighbour_actions and num_neighbours < 1:
        raise ValueError("critic_neighbour_actions needs an observation with neighbour slots "
                         f"(num_neighbours >= 1), got {num_neighbours}")
    actor_lr = learning_rate_schedule(config.actor_lr,
                                      actor_updates(num_updates, config.policy_delay),
                                      config.lr_final_fraction)
    critic_lr = learning_rate_schedule(config.critic_lr, num_updates, config.lr_final_fraction)
    return DDPG(
        config=config,
        action_scale=tuple(float(s) for s in action_scale),
        actor=Actor(hidden=config.actor_hidden, action_scale=tuple(action_scale),
                    output=config.actor_output, features=config.observation_features),
        critic=Critic(hidden=config.critic_hidden, output=config.critic_output,
                      layer_norm=config.critic_layer_norm, num_bins=config.critic_bins,
                      features=config.observation_features),
        actor_optimizer=_optimizer(config.optimizer, actor_lr, config.max_grad_norm),
        critic_optimizer=_optimizer(config.optimizer, critic_lr, config.max_grad_norm),
        actor_lr_schedule=actor_lr,
        critic_lr_schedule=critic_lr,
        num_neighbours=num_neighbours if config.critic_neighbour_actions else 0,
        gradient_axis=gradient_axis,
    )


