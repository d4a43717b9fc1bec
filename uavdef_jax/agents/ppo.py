"""PPO for the swarm: one actor shared by every UAV, and a critic of each UAV's own
observation (IPPO) or of its whole team (MAPPO).

The policy is a Gaussian over the actor's output u (units of the action bounds)
with a learned, state-independent log std per action component. The env gets the
`Actor`'s squash of u (``clip``: clip(u, -1, 1), or ``tanh``, times the bounds) and the
log-probability is that of u itself: the squash is a fixed part of the env, as in most
PPO code for bounded actions. The greedy policy is the squashed mean, the very `Actor`
of the DDPG learner, so that evaluation, export and the comparisons with the
heuristics read a PPO policy exactly as they read a DDPG one.

MAPPO's critic (`TeamCritic`) reads, for UAV i, its own observation and the mean of
an embedding of every team-mate's: invariant to the order of the team-mates and
defined for any swarm size (a lone UAV's team-mates contribute zeros).

The pieces are small pure functions, each tested against hand-computed values;
`make_ppo` binds them to an `AgentConfig` of ``kind: ppo``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from uavdef_jax.agents.ddpg import base_optimizer, clip_gradients, learning_rate_schedule
from uavdef_jax.agents.features import network_input
from uavdef_jax.agents.networks import Actor
from uavdef_jax.config import AgentConfig

Params = Any
ADVANTAGE_EPS = 1e-8  # added to the std when advantages are normalised
LOG_2PI = math.log(2.0 * math.pi)


def gaussian_log_prob(u: jax.Array, mean: jax.Array, log_std: jax.Array) -> jax.Array:
    """log N(u; mean, exp(log_std)^2), summed over the last axis (the action's components)."""
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * z**2 - log_std - 0.5 * LOG_2PI, axis=-1)


def gaussian_entropy(log_std: jax.Array) -> jax.Array:
    """Entropy of a diagonal Gaussian with std exp(log_std), summed over the last axis."""
    return jnp.sum(log_std + 0.5 * (1.0 + LOG_2PI), axis=-1)


def generalised_advantages(rewards: jax.Array, values: jax.Array, next_values: jax.Array,
                           terminated: jax.Array, done: jax.Array, gamma: float,
                           gae_lambda: float) -> tuple[jax.Array, jax.Array]:
    """GAE over a rollout: (advantages, value targets), each shaped like `rewards`.

    Every input is [T, ...], step t of the rollout along the first axis.
    `next_values[t]` is V of the observation that followed step t, the final one of
    its episode when step t ended it (the env's ``final_observation``), so that a
    truncated episode is bootstrapped from where it stopped; `terminated` steps
    (the episode's end is part of the task) are not bootstrapped at all. `done`
    (terminated or truncated) cuts the trace: the next step belongs to a new
    episode. The last step of the rollout is bootstrapped from `next_values[-1]`.
    """
    deltas = rewards + gamma * (1.0 - terminated) * next_values - values

    def backwards(later, step):
        delta, ended = step
        advantage = delta + gamma * gae_lambda * (1.0 - ended) * later
        return advantage, advantage

    _, advantages = jax.lax.scan(backwards, jnp.zeros_like(deltas[0]), (deltas, done),
                                 reverse=True)
    return advantages, advantages + values


def normalise(advantages: jax.Array, axis_name: str | None = None) -> jax.Array:
    """`advantages` shifted to mean 0 and scaled to std 1 over all their entries (with
    `axis_name`, inside `shard_map`: over the entries of every device, equal shares)."""
    def mean(x):
        local = jnp.mean(x)
        return local if axis_name is None else jax.lax.pmean(local, axis_name)

    centred = advantages - mean(advantages)
    return centred / (jnp.sqrt(mean(jnp.square(centred))) + ADVANTAGE_EPS)


def clipped_surrogate_loss(log_prob: jax.Array, old_log_prob: jax.Array,
                           advantages: jax.Array, clip_range: float) -> jax.Array:
    """PPO's policy loss: -mean(min(r A, clip(r, 1 - eps, 1 + eps) A)), r = p / p_old."""
    ratio = jnp.exp(log_prob - old_log_prob)
    clipped = jnp.clip(ratio, 1.0 - clip_range, 1.0 + clip_range)
    return -jnp.mean(jnp.minimum(ratio * advantages, clipped * advantages))


def value_loss(values: jax.Array, targets: jax.Array) -> jax.Array:
    """0.5 mean((V - target)^2)."""
    return 0.5 * jnp.mean((values - targets) ** 2)


class OwnCritic(nn.Module):
    """IPPO's critic: team observations [..., N, obs_dim] -> V [..., N], each UAV's value
    from its own observation alone."""

    hidden: Sequence[int]
    features: str = "raw"

    @nn.compact
    def __call__(self, team_obs: jnp.ndarray) -> jnp.ndarray:
        x = network_input(team_obs, self.features)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]


class TeamCritic(nn.Module):
    """MAPPO's critic: team observations [..., N, obs_dim] -> V [..., N].

    UAV i's value reads its own observation and the mean over its N - 1 team-mates
    of an embedding of theirs (zeros for a lone UAV): invariant to the team-mates'
    order, and the same parameters serve any swarm size.
    """

    hidden: Sequence[int]
    embedding: int
    features: str = "raw"

    @nn.compact
    def __call__(self, team_obs: jnp.ndarray) -> jnp.ndarray:
        x = network_input(team_obs, self.features)
        mates = nn.relu(nn.Dense(self.embedding)(nn.relu(nn.Dense(self.embedding)(x))))
        team_size = team_obs.shape[-2]
        others = (jnp.sum(mates, axis=-2, keepdims=True) - mates) / max(team_size - 1, 1)
        x = jnp.concatenate([x, others], axis=-1)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return nn.Dense(1)(x)[..., 0]


@struct.dataclass
class PPOState:
    """The learner's parameters ({"actor", "critic", "log_std" [2]}) and Adam's state."""

    params: Params
    opt_state: Any
    update_count: jax.Array  # [] int32, gradient steps taken


class Batch(NamedTuple):
    """Team steps of a rollout for one update, each entry [B, N, ...] (N UAVs)."""

    obs: jax.Array  # [B, N, obs_dim]
    u: jax.Array  # [B, N, 2] the sampled actor outputs (units of the action bounds)
    old_log_prob: jax.Array  # [B, N] their log-probability under the rollout's policy
    advantages: jax.Array  # [B, N]
    targets: jax.Array  # [B, N] value targets


class LossMetrics(NamedTuple):
    """What one update measured (means over its batch)."""

    policy_loss: jax.Array
    value_loss: jax.Array
    entropy: jax.Array
    approx_kl: jax.Array  # mean of (r - 1) - log r, r the probability ratio
    clip_fraction: jax.Array  # share of samples whose ratio left [1 - eps, 1 + eps]


@struct.dataclass
class PPO:
    """A PPO learner bound to a config: pure functions over `PPOState`."""

    config: AgentConfig = struct.field(pytree_node=False)
    action_scale: tuple[float, float] = struct.field(pytree_node=False)
    actor: Actor = struct.field(pytree_node=False)
    critic: nn.Module = struct.field(pytree_node=False)
    optimizer: optax.GradientTransformation = struct.field(pytree_node=False)
    # Inside `shard_map` over this mesh axis, each device holds a share of every minibatch:
    # the gradients, the advantages' moments and the metrics are averaged over it.
    gradient_axis: str | None = struct.field(pytree_node=False, default=None)

    def init(self, key: jax.Array, obs_dim: int, num_uavs: int) -> PPOState:
        """Fresh actor and critic, the log std at `log_std_init`."""
        actor_key, critic_key = jax.random.split(key)
        params = {
            "actor": self.actor.init(actor_key, jnp.zeros((obs_dim,), jnp.float32)),
            "critic": self.critic.init(critic_key,
                                       jnp.zeros((num_uavs, obs_dim), jnp.float32)),
            "log_std": jnp.full((2,), self.config.log_std_init, jnp.float32),
        }
        return PPOState(params=params, opt_state=self.optimizer.init(params),
                        update_count=jnp.zeros((), jnp.int32))

    def policy_params(self, state: PPOState) -> Params:
        """The actor parameters to evaluate and ship (the greedy policy is the squashed mean)."""
        return state.params["actor"]

    def act(self, actor_params: Params, obs: jax.Array) -> jax.Array:
        """Greedy action [..., 2] in physical units for observations [..., obs_dim]."""
        return self.actor.apply(actor_params, obs)

    def sample(self, params: Params, obs: jax.Array, key: jax.Array):
        """(u, action, log_prob) for observations [..., obs_dim]: u [..., 2] drawn from the
        policy, the action its squash in physical units, and log pi(u) [...]."""
        return self.sample_with_noise(params, obs,
                                      jax.random.normal(key, obs.shape[:-1] + (2,)))

    def sample_with_noise(self, params: Params, obs: jax.Array, standard_normal: jax.Array):
        """`sample` with its standard normal draw [..., 2] given."""
        mean = self.actor.apply(params["actor"], obs, squash=False)
        u = mean + jnp.exp(params["log_std"]) * standard_normal
        return u, self.actor.squash(u), gaussian_log_prob(u, mean, params["log_std"])

    def values(self, critic_params: Params, team_obs: jax.Array) -> jax.Array:
        """V [..., N] of team observations [..., N, obs_dim] (unscaled by reward_scale)."""
        return self.critic.apply(critic_params, team_obs)

    def loss(self, params: Params, batch: Batch) -> tuple[jax.Array, LossMetrics]:
        """Clipped surrogate + value_coef x value loss - entropy_coef x entropy, with the
        batch's advantages normalised."""
        config = self.config
        mean = self.actor.apply(params["actor"], batch.obs, squash=False)
        log_prob = gaussian_log_prob(batch.u, mean, params["log_std"])
        advantages = normalise(batch.advantages, self.gradient_axis)
        policy = clipped_surrogate_loss(log_prob, batch.old_log_prob, advantages,
                                        config.clip_range)
        critic = value_loss(self.values(params["critic"], batch.obs), batch.targets)
        entropy = gaussian_entropy(params["log_std"])
        log_ratio = log_prob - batch.old_log_prob
        metrics = LossMetrics(
            policy_loss=policy, value_loss=critic, entropy=entropy,
            approx_kl=jnp.mean(jnp.expm1(log_ratio) - log_ratio),
            clip_fraction=jnp.mean(jnp.abs(jnp.exp(log_ratio) - 1.0) > config.clip_range))
        return policy + config.value_coef * critic - config.entropy_coef * entropy, metrics

    def update(self, state: PPOState, batch: Batch) -> tuple[PPOState, LossMetrics]:
        """One gradient step on `batch` (with `gradient_axis`: this device's share of it)."""
        grads, metrics = jax.grad(self.loss, has_aux=True)(state.params, batch)
        if self.gradient_axis is not None:
            grads, metrics = jax.lax.pmean((grads, metrics), self.gradient_axis)
        updates, opt_state = self.optimizer.update(grads, state.opt_state, state.params)
        return PPOState(params=optax.apply_updates(state.params, updates),
                        opt_state=opt_state, update_count=state.update_count + 1), metrics


def make_ppo(config: AgentConfig, action_scale: tuple[float, float],
             num_updates: int = 0, gradient_axis: str | None = None) -> PPO:
    """Bind `config` (``kind: ppo``). The actor and its log std step with `actor_lr`, the
    critic with `critic_lr`, both after one clip of the joint gradient's global norm, and
    both rates decay linearly over `num_updates` gradient steps to `lr_final_fraction`.
    With `gradient_axis` every update averages its gradients over that mesh axis
    (`jax.lax.pmean`): the data-parallel step of `train.num_devices` > 1."""
    features = config.observation_features
    actor = Actor(hidden=tuple(config.actor_hidden), action_scale=tuple(action_scale),
                  output=config.actor_output, features=features)
    if config.critic_input == "team":
        critic = TeamCritic(hidden=tuple(config.critic_hidden),
                            embedding=config.team_embedding, features=features)
    else:
        critic = OwnCritic(hidden=tuple(config.critic_hidden), features=features)
    return PPO(config=config, action_scale=tuple(action_scale), actor=actor, critic=critic,
               optimizer=_optimizer_of_networks(config, num_updates),
               gradient_axis=gradient_axis)


def _optimizer_of_networks(config: AgentConfig, num_updates: int):
    def schedule(learning_rate):
        return learning_rate_schedule(learning_rate, num_updates, config.lr_final_fraction)

    by_network = optax.multi_transform(
        {"actor": base_optimizer(config.optimizer, schedule(config.actor_lr)),
         "critic": base_optimizer(config.optimizer, schedule(config.critic_lr))},
        {"actor": "actor", "log_std": "actor", "critic": "critic"})
    return optax.chain(clip_gradients(config.max_grad_norm), by_network)
