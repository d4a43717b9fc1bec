"""Run a policy on a batch of episodes inside one compiled loop.

A policy is either a baseline, `policy(key, obs [N, D], env_params) -> action [N, 2]`
(`uavdef_jax.baselines.Policy`), or a parametric policy, `policy(key, obs, env_params,
policy_params)`, whose parameters (e.g. an actor's weights) are passed to the rollout
as `policy_params`. The policy object is a static jit argument (hashable, compared by
value) and its parameters are traced, so one compiled rollout serves every
checkpoint and seed of the same network at the same swarm size.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from uavdef_jax.baselines import Policy
from uavdef_jax.devices import DATA_AXIS, device_mesh
from uavdef_jax.env.draws import sample_step_draws
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams

AT_BOUND = 0.99  # an action component this close to its bound counts as at the bound

ParametricPolicy = Callable[[jax.Array, jax.Array, EnvParams, Any], jax.Array]


class EpisodeOutcomes(NamedTuple):
    """The first episode of every env slot."""

    outcome: np.ndarray  # [E] int32, MODEL.md codes 1..4
    guidance: np.ndarray  # [E] int32, 0 pure pursuit, 1 collision course
    length: np.ndarray  # [E] int32, cycles
    crashes: np.ndarray  # [E] int32, UAVs outside the field at the end
    at_bound: np.ndarray  # [E, 2] float, share of the UAV-cycles with a_par, a_perp at a bound


class Trajectory(NamedTuple):
    """One recorded episode, T = its length in cycles (index 0 = the reset)."""

    uav_pos: np.ndarray  # [T + 1, N, 2]
    enemy_pos: np.ndarray  # [T + 1, 2]
    target_pos: np.ndarray  # [T + 1, 2]
    fired: np.ndarray  # [T + 1, N] bool, shots of the step that led to each frame
    outcome: int
    guidance: int
    attack_radius: float
    field_size: float


def play_first_episodes(env: UAVDefenseEnv, act, params: EnvParams, key: jax.Array,
                        num_episodes: int, mesh: Mesh | None = None) -> tuple[jax.Array, ...]:
    """Traceable core of `run_episodes`: (outcome, guidance, length, crashes), each [E],
    and at_bound [E, 2], the count of UAV-cycles whose a_par and a_perp were at a bound.

    `act(key, obs [E, N, D]) -> action [E, N, 2]` acts on all episodes at once;
    it may close over traced values (e.g. network parameters inside a jitted
    training program). An action component counts as at a bound when its
    magnitude is at least `AT_BOUND` of the bound (or beyond it: the env clips).
    With a `mesh` (one `data` axis) the episodes are split over its devices
    (XLA partitions the loop); the results are those of one device.
    """
    def act_with_carry(act_key, obs, state, done, carry):
        del state, done
        return act(act_key, obs), carry

    return play_first_episodes_with_carry(env, act_with_carry, params, key, num_episodes, (),
                                          mesh)[0]


def play_first_episodes_with_carry(env: UAVDefenseEnv, act, params: EnvParams, key: jax.Array,
                                   num_episodes: int, carry: Any,
                                   mesh: Mesh | None = None) -> tuple[tuple[jax.Array, ...], Any]:
    """`play_first_episodes` for an actor with a memory, which may read the env state:
    its results and the actor's final carry.

    `act(key, obs [E, N, D], state, done [E], carry) -> (action [E, N, 2], carry)` acts
    on all episodes at once (`done`: the episodes that have already ended, whose actions
    are ignored); `carry` is its initial memory (any pytree). The episodes, and
    the env's draws on every step, are those of `play_first_episodes` with the same
    `key`: `act` gets a key of its own stream, never the env's step keys.
    """
    def spread(tree):
        if mesh is None:
            return tree
        return jax.lax.with_sharding_constraint(tree, NamedSharding(mesh, P(DATA_AXIS)))

    reset_keys = jax.random.split(key, num_episodes + 1)
    obs, state = spread(jax.vmap(env.reset, (0, None))(reset_keys[1:], params))
    zeros = jnp.zeros(num_episodes, jnp.int32)

    def step(step_key, state, action):
        """`env.step`'s cycle, on the same draws, without its auto-reset: an episode that
        has ended is never read again (half the observation work, a smaller program)."""
        return env.step_without_reset(state, action, sample_step_draws(step_key, params),
                                      params)

    bound = jnp.stack([params.accel_tangential_max, params.accel_normal_max])

    def not_all_done(loop):
        return ~jnp.all(loop[3])

    def body(loop):
        obs, state, key, done, outcome, guidance, length, crashes, at_bound, carry = loop
        key, act_key, step_key = jax.random.split(key, 3)
        action, carry = act(act_key, obs, state, done, carry)
        near_bound = jnp.abs(action) >= AT_BOUND * bound  # [E, N, 2]
        at_bound = at_bound + jnp.where(done[:, None], 0,
                                        jnp.sum(near_bound, axis=1, dtype=jnp.int32))
        obs, state, _, terminated, truncated, info = jax.vmap(step)(
            jax.random.split(step_key, num_episodes), state, action)
        obs, state = spread((obs, state))
        ends_now = (terminated | truncated) & ~done
        outcome = jnp.where(ends_now, info["outcome"], outcome)
        guidance = jnp.where(ends_now, info["guidance"], guidance)
        length = jnp.where(ends_now, info["episode_length"], length)
        crashes = jnp.where(ends_now, jnp.sum(info["crashed"], axis=-1), crashes)
        return (obs, state, key, done | ends_now, outcome, guidance, length, crashes, at_bound,
                carry)

    init = (obs, state, reset_keys[0], zeros.astype(bool), zeros, zeros, zeros, zeros,
            jnp.zeros((num_episodes, 2), jnp.int32), carry)
    final = jax.lax.while_loop(not_all_done, body, init)
    return final[4:9], final[9]


def as_outcomes(raw: tuple[jax.Array, ...], params: EnvParams) -> EpisodeOutcomes:
    """`EpisodeOutcomes` of what `play_first_episodes` returns (on the host; at_bound as
    the share of each episode's UAV-cycles)."""
    outcome, guidance, length, crashes, at_bound = (np.asarray(a) for a in raw)
    return EpisodeOutcomes(outcome, guidance, length, crashes,
                           at_bound=at_bound / (length[:, None] * params.num_uavs))


def bind_parameters(policy: Policy | ParametricPolicy, policy_params: Any) -> Policy:
    """`policy` as a baseline-shaped `policy(key, obs, env_params)`: itself when
    `policy_params` is None, else with `policy_params` passed on every call."""
    if policy_params is None:
        return policy

    def bound(key: jax.Array, obs: jax.Array, env_params: EnvParams) -> jax.Array:
        return policy(key, obs, env_params, policy_params)

    return bound


@partial(jax.jit, static_argnames=("env", "policy", "num_episodes", "mesh"))
def _first_episodes(env, policy, params, key, num_episodes, mesh, policy_params):
    bound = bind_parameters(policy, policy_params)

    def act(act_key, obs):
        return jax.vmap(bound, (0, 0, None))(jax.random.split(act_key, num_episodes), obs, params)

    return play_first_episodes(env, act, params, key, num_episodes, mesh)


def run_episodes(
    env: UAVDefenseEnv, policy: Policy | ParametricPolicy, params: EnvParams, key: jax.Array,
    num_episodes: int, num_devices: int = 1, policy_params: Any = None,
) -> EpisodeOutcomes:
    """Play `num_episodes` independent episodes (one per env slot) to their end.

    `policy_params` are the parameters of a parametric policy (None for a
    baseline). Compiles once per (env, policy, num_episodes, static params,
    num_devices, shapes of `policy_params`); the loop stops as soon as every
    episode has ended. `num_devices` > 1 splits the episodes over the first
    devices of `jax.devices()` (the same outcomes).
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes={num_episodes} must be >= 1")
    mesh = device_mesh(num_devices) if num_devices > 1 else None
    return as_outcomes(_first_episodes(env, policy, params, key, num_episodes, mesh,
                                       policy_params), params)


@partial(jax.jit, static_argnames=("env", "policy", "num_steps"))
def _scan_episode(env, policy, params, key, num_steps, policy_params):
    policy = bind_parameters(policy, policy_params)
    reset_key, key = jax.random.split(key)
    obs, state = env.reset(reset_key, params)

    def body(carry, step_key):
        obs, state = carry
        act_key, env_key = jax.random.split(step_key)
        action = policy(act_key, obs, params)
        draws = sample_step_draws(env_key, params)
        obs, state, _, terminated, truncated, info = env.step_without_reset(
            state, action, draws, params
        )
        frame = (state.uav_pos, state.enemy_pos, state.target_pos, info["fired"],
                 terminated | truncated, info["outcome"])
        return (obs, state), frame

    _, frames = jax.lax.scan(body, (obs, state), jax.random.split(key, num_steps))
    return state, frames


def record_episode(
    env: UAVDefenseEnv, policy: Policy | ParametricPolicy, params: EnvParams, key: jax.Array,
    policy_params: Any = None,
) -> Trajectory:
    """Record one episode frame by frame (no auto-reset), for plots and animations.

    `policy_params` as in `run_episodes`: one compile serves every parameter set.
    """
    start, (uav, enemy, target, fired, done, outcome) = _scan_episode(
        env, policy, params, key, int(params.max_steps), policy_params
    )
    length = int(np.argmax(np.asarray(done))) + 1
    return Trajectory(
        uav_pos=np.concatenate([np.asarray(start.uav_pos)[None], np.asarray(uav)[:length]]),
        enemy_pos=np.concatenate([np.asarray(start.enemy_pos)[None], np.asarray(enemy)[:length]]),
        target_pos=np.concatenate(
            [np.asarray(start.target_pos)[None], np.asarray(target)[:length]]
        ),
        fired=np.concatenate(
            [np.zeros((1, params.num_uavs), bool), np.asarray(fired)[:length]]
        ),
        outcome=int(outcome[length - 1]),
        guidance=int(start.guidance),
        attack_radius=float(params.attack_radius),
        field_size=float(params.field_size),
    )
