"""The environment: a stateless object whose pure methods step ONE episode.

Batch it with `jax.vmap` over keys/states/actions (and over params for domain
randomisation). `step` auto-resets finished episodes.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uavdef_jax.env import combat, dynamics, reward, sensing
from uavdef_jax.env.draws import StepDraws, sample_reset_draws, sample_step_draws
from uavdef_jax.env.generator import initial_state
from uavdef_jax.env.geometry import norm, outside_field
from uavdef_jax.env.params import EnvParams, convert_overrides, validate_params
from uavdef_jax.env.spaces import Box
from uavdef_jax.env.state import EnvState, as_float32

StepResult = tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]


class UAVDefenseEnv:
    """UAV swarm cooperative defense (docs/model.md). Holds no state or settings.

    Every method takes the `EnvParams` explicitly, so one env object serves any
    params and a jitted function never captures stale settings. All instances
    compare equal, so passing a new one as a static jit argument does not recompile.
    """

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self)

    def __hash__(self) -> int:
        return hash(type(self))

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """Start an episode.

        Returns:
            obs [N, 10 + 8k] float32 and the initial `EnvState`.
        """
        state = initial_state(sample_reset_draws(key, params), params, jnp.int32(0))
        return sensing.observe(state, params), state

    def step(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> StepResult:
        """Advance one cycle; a finished episode is replaced by a fresh one.

        Args:
            key: PRNG key for this step (detection noise, kills, auto-reset), of
                any JAX impl, e.g. `jax.random.key(seed, impl="rbg")`; its words
                come from `draws.random_words` (docs/model.md, "Random draws").
            state: the episode's state.
            action: [N, 2] (a_par, a_perp) in units/s^2; clipped to the bounds,
                non-finite rows are treated as zero acceleration.
            params: env params.

        Returns:
            obs [N, D] float32 (positions / field_size, velocities / enemy_speed),
            next state, reward [N] float32 (one per UAV), terminated [] bool
            (outcomes 1-3), truncated [] bool (outcome 4, timeout), and info
            (docs/model.md, "Info of env.step"; "final_observation" is the
            observation before the auto-reset, for bootstrapping at truncation).

        Raises:
            ValueError: at trace time, if `action` is not [N, 2].
        """
        return self.step_with_draws(state, action, sample_step_draws(key, params), params)

    def step_with_draws(
        self, state: EnvState, action: jax.Array, draws: StepDraws, params: EnvParams
    ) -> StepResult:
        """`step` with its random draws given explicitly (used to replay them elsewhere)."""
        stepped, rewards, terminated, truncated, info = self._advance(state, action, draws, params)
        done = terminated | truncated
        fresh = initial_state(draws.reset, params, state.episode_index + 1)
        next_state = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped)
        # Both observations in one batched call: half the kernels of two calls on the CPU.
        pair = jax.tree.map(lambda a, b: jnp.stack([a, b]), stepped, next_state)
        final_obs, next_obs = jax.vmap(sensing.observe, (0, None))(pair, params)
        info = {**info, "final_observation": final_obs}
        return next_obs, next_state, rewards, terminated, truncated, info

    def step_without_reset(
        self, state: EnvState, action: jax.Array, draws: StepDraws, params: EnvParams
    ) -> StepResult:
        """One cycle without auto-reset (the returned state may be a finished episode).

        Same returns as `step`, except that the state and observation are those
        after the step even when it ends the episode (no "final_observation").
        """
        next_state, rewards, terminated, truncated, info = self._advance(
            state, action, draws, params
        )
        return sensing.observe(next_state, params), next_state, rewards, terminated, truncated, info

    def _advance(
        self, state: EnvState, action: jax.Array, draws: StepDraws, params: EnvParams
    ) -> tuple[EnvState, jax.Array, jax.Array, jax.Array, dict[str, jax.Array]]:
        """The physics of one cycle: next state, rewards, terminated, truncated, info."""
        if action.shape != (params.num_uavs, 2):
            raise ValueError(
                f"action has shape {action.shape}; expected (num_uavs, 2) = "
                f"({params.num_uavs}, 2) for one episode (vmap for a batch)"
            )
        accel, invalid_actions = dynamics.sanitize_actions(action, params)
        uav_pos, uav_vel = dynamics.move_uavs(state.uav_pos, state.uav_vel, accel, params)
        crashed = outside_field(uav_pos, params.field_size)
        enemy_pos, target_pos = dynamics.move_enemy_and_target(
            state.enemy_pos, state.target_pos, state.guidance, params
        )

        enemy_distance = norm(enemy_pos - uav_pos)
        fired, kills, cooldown = combat.resolve_attacks(
            enemy_distance, crashed, state.uav_cooldown, draws.kill_u, params
        )
        enemy_destroyed = jnp.any(kills)
        target_destroyed = (~enemy_destroyed) & combat.swept_impact(
            state.enemy_pos, state.target_pos, enemy_pos, target_pos, params.hit_radius
        )

        detected = sensing.detect_enemy(enemy_pos, enemy_distance, draws.detection_noise, params)
        step_count = state.step_count + 1
        outcome = reward.outcome_code(
            enemy_destroyed, target_destroyed, jnp.any(crashed), step_count, params
        )
        shaping = reward.shaping_reward(
            state.uav_pos, state.uav_vel, state.enemy_pos, enemy_distance,
            norm(enemy_pos - target_pos), params,
        )
        rewards = reward.uav_rewards(outcome, crashed, kills, shaping, params)

        next_state = as_float32(state.replace(
            uav_pos=uav_pos,
            uav_vel=uav_vel,
            uav_cooldown=cooldown,
            detected_enemy_pos=detected,
            detected_enemy_vel=(detected - state.detected_enemy_pos) / params.dt,
            enemy_pos=enemy_pos,
            target_pos=target_pos,
            step_count=step_count,
        ))
        terminated = (outcome != reward.RUNNING) & (outcome != reward.TIMEOUT)
        info = {
            "outcome": outcome,
            "guidance": state.guidance,
            "episode_length": step_count,
            "episode_index": state.episode_index,
            "invalid_actions": invalid_actions,
            "crashed": crashed,
            "fired": fired,
            "kills": kills,
        }
        return next_state, rewards.astype(jnp.float32), terminated, outcome == reward.TIMEOUT, info

    def observe(self, state: EnvState, params: EnvParams) -> jax.Array:
        """Observation [N, D] of a state."""
        return sensing.observe(state, params)

    def observation_space(self, params: EnvParams) -> Box:
        """Observations: float32 [N, 10 + 8k], unbounded (noisy velocities)."""
        shape = (params.num_uavs, params.observation_dim)
        return Box(np.full(shape, -np.inf, np.float32), np.full(shape, np.inf, np.float32),
                   shape, np.dtype(np.float32))

    def action_space(self, params: EnvParams) -> Box:
        """Actions: float32 [N, 2], (a_par, a_perp) within +-(2, 1) units/s^2 by default.

        Works with traced params too (the bounds are then traced arrays).
        """
        bound = jnp.stack([params.accel_tangential_max, params.accel_normal_max])
        high = jnp.broadcast_to(bound.astype(jnp.float32), (params.num_uavs, 2))
        return Box(-high, high, (params.num_uavs, 2), np.dtype(np.float32))


def make_params(num_uavs: int = 5, **overrides: Any) -> EnvParams:
    """Validated `EnvParams` from MODEL.md's defaults plus overrides.

    Each override is converted to its field's type first (`convert_overrides`: a
    float field takes ints, floats and "5e-2"-style strings, never booleans).

    Raises:
        ValueError: an unknown field name, a value of the wrong type or outside its
            allowed range, naming the field.
    """
    return validate_params(EnvParams(num_uavs=num_uavs, **convert_overrides(overrides)))


def make(num_uavs: int | str = 5, **overrides: Any) -> tuple[UAVDefenseEnv, EnvParams]:
    """Create the env and its validated params.

    Args:
        num_uavs: swarm size, 1..64, or the name of a registered scenario
            (`uavdef_jax.scenarios.SCENARIOS`, e.g. ``"hard-3uav-v1"``), which sets the
            swarm size and its own `EnvParams` overrides.
        **overrides: any `EnvParams` field (see its docstring for units); on top of a
            scenario's values.

    Returns:
        `(env, params)`; call `env.reset(key, params)` and
        `env.step(key, state, action, params)` for one episode and `vmap` them.

    Raises:
        ValueError: an unknown scenario, field or invalid value, naming it.
    """
    if isinstance(num_uavs, str):
        from uavdef_jax.scenarios import make_params as scenario_params

        return UAVDefenseEnv(), scenario_params(num_uavs, **overrides)
    return UAVDefenseEnv(), make_params(num_uavs, **overrides)
