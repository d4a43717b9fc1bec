"""DDPG with parameter sharing (MODEL.md): losses, updates and exploration.

Every UAV's transition is its own sample; one actor and one critic serve the
whole swarm. The pieces are small pure functions so that each can be tested
against hand-computed values; `make_ddpg` binds them to a config.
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
        """Fresh networks; targets start equal to (copies of) the eval networks."""
        actor_key, critic_key = jax.random.split(key)
        obs = jnp.zeros((obs_dim,), jnp.float32)
        actor_params = self.actor.init(actor_key, obs)
        critic_params = self.critic.init(critic_key, obs, jnp.zeros((2,), jnp.float32))
        return DDPGState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_actor_params=jax.tree.map(jnp.copy, actor_params),
            target_critic_params=jax.tree.map(jnp.copy, critic_params),
            actor_opt_state=self.actor_optimizer.init(actor_params),
            critic_opt_state=self.critic_optimizer.init(critic_params),
            update_count=jnp.zeros((), jnp.int32),
        )

    def act(self, actor_params: Params, obs: jax.Array) -> jax.Array:
        """Greedy action [..., 2] in physical units for observations [..., obs_dim]."""
        return self.actor.apply(actor_params, obs)

    def q_value(self, critic_params: Params, obs: jax.Array, action: jax.Array) -> jax.Array:
        """Q(s, a) [...] for a physical action (normalised by the bounds inside)."""
        return self.critic.apply(critic_params, obs, action / jnp.asarray(self.action_scale))

    def td_errors(self, state: DDPGState, batch: Transition) -> jax.Array:
        """y - Q(s, a) with the current eval critic and the target networks."""
        return self._target(state, batch) - self.q_value(state.critic_params, batch.obs,
                                                         batch.action)

    def _target(self, state: DDPGState, batch: Transition) -> jax.Array:
        next_action = self.act(state.target_actor_params, batch.next_obs)
        next_q = self.q_value(state.target_critic_params, batch.next_obs, next_action)
        return jax.lax.stop_gradient(td_target(batch.reward, batch.terminated, next_q,
                                               self.config.gamma, self.config.reward_scale))

    def critic_loss(self, critic_params, state, batch, weights):
        """mean(w (y - Q)^2); returns (loss, (td errors, Q))."""
        q = self.q_value(critic_params, batch.obs, batch.action)
        loss, td = weighted_squared_td(q, self._target(state, batch), weights)
        return loss, (td, q)

    def actor_loss(self, actor_params, critic_params, obs):
        """-mean Q(s, mu(s)): the deterministic policy gradient."""
        return -jnp.mean(self.q_value(critic_params, obs, self.act(actor_params, obs)))

    def update(
        self, state: DDPGState, batch: Transition, weights: jax.Array
    ) -> tuple[DDPGState, jax.Array, UpdateMetrics]:
        """One gradient step of critic then actor, then the periodic target update.

        Returns the new state, the TD errors of the batch [B] (for priorities)
        and the update's metrics.
        """
        (critic_loss, (td, q)), critic_grads = jax.value_and_grad(
            self.critic_loss, has_aux=True)(state.critic_params, state, batch, weights)
        updates, critic_opt_state = self.critic_optimizer.update(
            critic_grads, state.critic_opt_state, state.critic_params)
        critic_params = optax.apply_updates(state.critic_params, updates)

        actor_loss, actor_grads = jax.value_and_grad(self.actor_loss)(
            state.actor_params, critic_params, batch.obs)
        updates, actor_opt_state = self.actor_optimizer.update(
            actor_grads, state.actor_opt_state, state.actor_params)
        actor_params = optax.apply_updates(state.actor_params, updates)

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


