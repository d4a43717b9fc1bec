"""DDPG with parameter sharing (MODEL.md): losses, updates and exploration.

Every UAV's transition is its own sample; one actor and one critic serve the
whole swarm. TD3's stabilisers are options of the same learner (`AgentConfig`):
twin critics with clipped double Q, a delayed actor, target policy smoothing;
so is a moving average of the actor as the evaluated policy. The pieces are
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

Params = Any


class Transition(NamedTuple):
    """One UAV's step; fields may carry any leading batch shape."""

    obs: jax.Array  # [..., obs_dim]
    action: jax.Array  # [..., 2] physical units, as executed (after noise and clipping)
    reward: jax.Array  # [...]
    next_obs: jax.Array  # [..., obs_dim], the pre-reset observation at episode ends
    terminated: jax.Array  # [...] float32, 1.0 where the episode ended by outcome 1-3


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


def td_target(reward, terminated, next_q, gamma, reward_scale):
    """y = reward_scale * r + gamma * (1 - terminated) * Q_T(s', mu_T(s')).

    A truncated (timeout) transition is not terminated: it bootstraps from the
    pre-reset observation.
    """
    return reward_scale * reward + gamma * (1.0 - terminated) * next_q


def weighted_squared_td(q, target, weights):
    """Critic loss mean(w * (y - Q)^2) and the TD errors y - Q (importance weights w)."""
    td = target - q
    return jnp.mean(weights * jnp.square(td)), td


def soft_update(target_params: Params, online_params: Params, sliding_factor: float) -> Params:
    """theta_T <- k theta_T + (1 - k) theta_E (MODEL.md; k = 0.2 in the paper)."""
    return jax.tree.map(lambda t, e: sliding_factor * t + (1.0 - sliding_factor) * e,
                        target_params, online_params)


def noise_sigma(episode_index, sigma_init, decay, sigma_min):
    """Exploration std sigma = max(init * decay^episode, min); `episode_index` per env slot."""
    return jnp.maximum(sigma_init * jnp.power(decay, episode_index.astype(jnp.float32)),
                       sigma_min)


def add_exploration_noise(key, action, sigma, action_scale):
    """action + N(0, sigma^2) per component, clipped to +-action_scale.

    action: [..., 2]; sigma broadcasts against action[..., 0] (one std per UAV or env).
    """
    noise = jax.random.normal(key, action.shape, action.dtype) * sigma[..., None]
    bound = jnp.asarray(action_scale, action.dtype)
    return jnp.clip(action + noise, -bound, bound)


def make_optimizer(name: str, learning_rate: float, max_grad_norm: float,
                   num_updates: int = 0, lr_final_fraction: float = 1.0):
    """RMSProp (the paper's), Adam or SGD, optionally after a global-norm clip.

    With `lr_final_fraction` < 1 the learning rate decays linearly to that
    fraction of `learning_rate` over `num_updates` updates, then stays there.
    """
    if lr_final_fraction < 1.0 and num_updates > 0:
        learning_rate = optax.linear_schedule(learning_rate, learning_rate * lr_final_fraction,
                                              num_updates)
    base = {"rmsprop": optax.rmsprop, "adam": optax.adam, "sgd": optax.sgd}[name](learning_rate)
    if max_grad_norm > 0:
        return optax.chain(optax.clip_by_global_norm(max_grad_norm), base)
    return base


@struct.dataclass
class DDPG:
    """A DDPG learner bound to a config: pure functions over `DDPGState`."""

    config: AgentConfig = struct.field(pytree_node=False)
    action_scale: tuple[float, float] = struct.field(pytree_node=False)
    actor: Actor = struct.field(pytree_node=False)
    critic: Critic = struct.field(pytree_node=False)
    actor_optimizer: optax.GradientTransformation = struct.field(pytree_node=False)
    critic_optimizer: optax.GradientTransformation = struct.field(pytree_node=False)

    def init(self, key: jax.Array, obs_dim: int) -> DDPGState:
        """Fresh networks; targets start equal to (copies of) the eval networks.

        With `twin_critics` the critic parameters carry a leading axis of 2.
        """
        actor_key, critic_key = jax.random.split(key)
        obs = jnp.zeros((obs_dim,), jnp.float32)
        action = jnp.zeros((2,), jnp.float32)
        actor_params = self.actor.init(actor_key, obs)
        if self.config.twin_critics:
            critic_params = jax.vmap(self.critic.init, (0, None, None))(
                jax.random.split(critic_key), obs, action)
        else:
            critic_params = self.critic.init(critic_key, obs, action)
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

    def policy_params(self, state: DDPGState) -> Params:
        """The actor parameters to evaluate and ship: the moving average if enabled."""
        if self.config.policy_average > 0:
            return state.averaged_actor_params
        return state.actor_params

    def act(self, actor_params: Params, obs: jax.Array) -> jax.Array:
        """Greedy action [..., 2] in physical units for observations [..., obs_dim]."""
        return self.actor.apply(actor_params, obs)

    def q_value(self, critic_params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Q(s, a) [...] for a physical action (normalised by the bounds inside).

        With twin critics this is the first critic's value, the one the actor follows.
        """
        return self.critic_values(critic_params, obs, action)[0]

    def critic_values(self, critic_params: Params, obs: jax.Array,
                      action: jax.Array) -> jax.Array:
        """Q of every critic [num_critics, ...] (num_critics is 2 with twin critics, else 1)."""
        normalised = action / jnp.asarray(self.action_scale)
        if self.config.twin_critics:
            return jax.vmap(self.critic.apply, (0, None, None))(critic_params, obs, normalised)
        return self.critic.apply(critic_params, obs, normalised)[None]

    def td_errors(self, state: DDPGState, batch: Transition) -> jax.Array:
        """y - Q(s, a) with the current eval critic and the target networks."""
        return self._target(state, batch) - self.q_value(state.critic_params, batch.obs,
                                                         batch.action)

    def _target(self, state: DDPGState, batch: Transition,
                noise_key: jax.Array | None = None) -> jax.Array:
        """TD target from the (smaller) target Q of the target action.

        With `noise_key` and `target_noise_sigma` > 0 the target action is
        smoothed by clipped Gaussian noise (TD3).
        """
        next_action = self.act(state.target_actor_params, batch.next_obs)
        sigma = self.config.target_noise_sigma
        if noise_key is not None and sigma > 0:
            scale = jnp.asarray(self.action_scale)
            clip = self.config.target_noise_clip
            noise = jnp.clip(sigma * jax.random.normal(noise_key, next_action.shape), -clip, clip)
            next_action = jnp.clip(next_action + noise * scale, -scale, scale)
        next_q = jnp.min(self.critic_values(state.target_critic_params, batch.next_obs,
                                            next_action), axis=0)
        return jax.lax.stop_gradient(td_target(batch.reward, batch.terminated, next_q,
                                               self.config.gamma, self.config.reward_scale))

    def critic_loss(self, critic_params, state, batch, weights, noise_key=None):
        """Sum over critics of mean(w (y - Q)^2); returns (loss, (first critic's TD errors, Q))."""
        target = self._target(state, batch, noise_key)
        q = self.critic_values(critic_params, batch.obs, batch.action)
        losses, td = jax.vmap(weighted_squared_td, (0, None, None))(q, target, weights)
        return jnp.sum(losses), (td[0], q[0])

    def actor_loss(self, actor_params, critic_params, obs):
        """-mean Q(s, mu(s)): the deterministic policy gradient."""
        return -jnp.mean(self.q_value(critic_params, obs, self.act(actor_params, obs)))

    def _actor_step(self, state: DDPGState, critic_params: Params, obs: jax.Array):
        """(actor loss, new actor params, new actor optimiser state)."""
        actor_loss, actor_grads = jax.value_and_grad(self.actor_loss)(
            state.actor_params, critic_params, obs)
        updates, actor_opt_state = self.actor_optimizer.update(
            actor_grads, state.actor_opt_state, state.actor_params)
        return actor_loss, optax.apply_updates(state.actor_params, updates), actor_opt_state

    def update(
        self, state: DDPGState, batch: Transition, weights: jax.Array,
        noise_key: jax.Array | None = None,
    ) -> tuple[DDPGState, jax.Array, UpdateMetrics]:
        """One gradient step of critic then actor, then the periodic target update.

        With `policy_delay` d > 1 the actor steps only on every d-th update
        (its loss reads 0 on the others). `noise_key` drives target policy
        smoothing when it is enabled.

        Returns the new state, the TD errors of the batch [B] (for priorities)
        and the update's metrics.
        """
        (critic_loss, (td, q)), critic_grads = jax.value_and_grad(
            self.critic_loss, has_aux=True)(state.critic_params, state, batch, weights,
                                            noise_key)
        updates, critic_opt_state = self.critic_optimizer.update(
            critic_grads, state.critic_opt_state, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, updates)

        if self.config.policy_delay > 1:
            actor_loss, actor_params, actor_opt_state = jax.lax.cond(
                state.update_count % self.config.policy_delay == 0,
                lambda: self._actor_step(state, critic_params, batch.obs),
                lambda: (jnp.zeros((), jnp.float32), state.actor_params,
                         state.actor_opt_state))
        else:
            actor_loss, actor_params, actor_opt_state = self._actor_step(
                state, critic_params, batch.obs)

        update_count = state.update_count + 1
        refresh = update_count % self.config.target_update_period == 0
        k = self.config.target_sliding_factor
        target_actor = _select(refresh, soft_update(state.target_actor_params, actor_params, k),
                               state.target_actor_params)
        target_critic = _select(refresh, soft_update(state.target_critic_params, critic_params,
                                                     k), state.target_critic_params)
        new_state = DDPGState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=target_actor,
            target_critic_params=target_critic,
            actor_opt_state=actor_opt_state,
            critic_opt_state=critic_opt_state,
            update_count=update_count,
            averaged_actor_params=soft_update(state.averaged_actor_params, actor_params,
                                              self.config.policy_average),
        )
        return new_state, td, UpdateMetrics(critic_loss, actor_loss, jnp.mean(q))


def _select(flag: jax.Array, if_true: Params, if_false: Params) -> Params:
    return jax.tree.map(lambda a, b: jnp.where(flag, a, b), if_true, if_false)


def make_ddpg(config: AgentConfig, action_scale: tuple[float, float],
              num_updates: int = 0) -> DDPG:
    """Bind the networks and optimisers of `config`.

    Args:
        config: the agent section of a config.
        action_scale: (a_par_max, a_perp_max), the action bounds in units/s^2.
        num_updates: updates of the run, the horizon of the learning-rate decay.
    """
    schedule = dict(num_updates=num_updates, lr_final_fraction=config.lr_final_fraction)
    return DDPG(
        config=config,
        action_scale=tuple(float(s) for s in action_scale),
        actor=Actor(hidden=config.actor_hidden, action_scale=tuple(action_scale)),
        critic=Critic(hidden=config.critic_hidden, output=config.critic_output),
        actor_optimizer=make_optimizer(config.optimizer, config.actor_lr, config.max_grad_norm,
                                       **schedule),
        critic_optimizer=make_optimizer(config.optimizer, config.critic_lr,
                                        config.max_grad_norm, **schedule),
    )


