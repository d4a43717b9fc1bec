"""The env behind JaxMARL's multi-agent API, without importing JaxMARL.

`JaxMARLEnv` has the interface of `jaxmarl.environments.multi_agent_env.MultiAgentEnv`
(`reset(key)`, `step(key, state, actions, reset_state=None)`, `step_env`, `get_obs`,
`agents`, `num_agents`, `observation_spaces` / `action_spaces` and their per-agent
getters), so JaxMARL's `LogWrapper` and an IPPO loop run on it unchanged. The params
are a field of the adapter; `reset` and `step` are pure, for ONE episode (vmap them).

How the env maps onto the API:
- agents ``uav_0 ... uav_{N-1}``; observations and actions are dicts of [D] float32
  and [2] float32 (a_par, a_perp in units/s^2, clipped to `action_space(agent)`);
- `rewards[agent]` is that UAV's own reward (the native per-UAV reward);
- the swarm's episode ends as a whole, so every `dones[agent]` and `dones["__all__"]`
  are ``terminated | truncated`` (JaxMARL's dones do not tell a timeout from a natural
  end; `infos["truncated"]` does);
- `step` auto-resets like the native env (same key, same result); with `reset_state`,
  a finished episode continues from that state instead;
- every leaf of `infos` is [N], one value per agent (scalars broadcast), as JaxMARL's
  baselines reshape infos to one row per actor: the native info entries (outcome,
  guidance, episode_length, episode_index, invalid_actions, crashed, fired, kills)
  plus terminated and truncated. The observation before an auto-reset ([N, D]) is
  not in it; `step_env` returns it.

Wrappers of `jaxmarl.wrappers.baselines` that need discrete actions (`CTRolloutManager`
of the Q-learning baselines reads `action_space(agent).n`) do not apply: the actions
are continuous accelerations.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uavdef_jax.adapters.agents import (
    ACTION_SIZE,
    agent_bounds,
    agent_names,
    agent_span,
    check_actions,
)
from uavdef_jax.env.draws import sample_step_draws
from uavdef_jax.env.environment import make
from uavdef_jax.env.spaces import Box
from uavdef_jax.env.state import EnvState

Observations = dict[str, jax.Array]


class JaxMARLEnv:
    """UAV swarm defense with JaxMARL's `MultiAgentEnv` interface (see the module doc).

    Args:
        num_uavs: swarm size N = `num_agents`, 1..64.
        **param_overrides: any `EnvParams` field (`uavdef_jax.make`).

    Raises:
        ValueError: an invalid `num_uavs` or override (the message names it).
    """

    def __init__(self, num_uavs: int = 5, **param_overrides: Any) -> None:
        self._env, self.params = make(num_uavs, **param_overrides)
        self.num_agents = num_uavs
        self.agents = agent_names(num_uavs)
        obs_low, obs_high = agent_bounds(self._env.observation_space(self.params))
        act_low, act_high = agent_bounds(self._env.action_space(self.params))
        observation_space = Box(obs_low, obs_high, obs_low.shape, np.dtype(np.float32))
        action_space = Box(act_low, act_high, (ACTION_SIZE,), np.dtype(np.float32))
        self.observation_spaces = dict.fromkeys(self.agents, observation_space)
        self.action_spaces = dict.fromkeys(self.agents, action_space)

    @property
    def name(self) -> str:
        """Environment name."""
        return "UAVDefense"

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        """One class: every agent is a UAV (``{"uav": agents}``)."""
        return {"uav": list(self.agents)}

    def observation_space(self, agent: str) -> Box:
        """float32 [D] (D = 10 + 8k, 34 by default), unbounded."""
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> Box:
        """float32 [2], (a_par, a_perp) within +-(2, 1) units/s^2 by default."""
        return self.action_spaces[self._known(agent)]

    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: jax.Array) -> tuple[Observations, EnvState]:
        """Start an episode: observations {agent: [D] float32} and the `EnvState`."""
        obs, state = self._env.reset(key, self.params)
        return self._per_agent(obs), state

    @partial(jax.jit, static_argnums=(0,))
    def step(
        self,
        key: jax.Array,
        state: EnvState,
        actions: dict[str, jax.Array],
        reset_state: EnvState | None = None,
    ) -> tuple[Observations, EnvState, dict, dict, dict]:
        """One step of the episode, auto-resetting it when it ends.

        Args:
            key: PRNG key for this step.
            state: the episode's state.
            actions: {agent: [2] (a_par, a_perp) in units/s^2} for every agent.
            reset_state: where a finished episode continues (default: a fresh
                episode drawn from `key`, exactly as the native `env.step`).

        Returns:
            (observations, state, rewards {agent: [] float32},
            dones {agent and "__all__": [] bool}, infos {name: [N]}).

        Raises:
            TypeError / ValueError: at trace time, for a bad actions dict.
        """
        action = self._stacked(actions)
        if reset_state is None:
            obs, next_state, reward, terminated, truncated, info = self._env.step(
                key, state, action, self.params
            )
        else:
            obs, next_state, reward, terminated, truncated, info = self._env.step_without_reset(
                state, action, sample_step_draws(key, self.params), self.params
            )
            done = terminated | truncated
            next_state = jax.tree.map(lambda r, s: jnp.where(done, r, s), reset_state,
                                      next_state)
            obs = self._env.observe(next_state, self.params)
        return (self._per_agent(obs), next_state,
                *self._rewards_dones_infos(reward, terminated, truncated, info))

    def step_env(
        self, key: jax.Array, state: EnvState, actions: dict[str, jax.Array]
    ) -> tuple[Observations, EnvState, dict, dict, dict]:
        """`step` without auto-reset: the state and observations after the step, even
        when it ends the episode (the same key gives the same step as `step`)."""
        obs, next_state, reward, terminated, truncated, info = self._env.step_without_reset(
            state, self._stacked(actions), sample_step_draws(key, self.params), self.params
        )
        return (self._per_agent(obs), next_state,
                *self._rewards_dones_infos(reward, terminated, truncated, info))

    def get_obs(self, state: EnvState) -> Observations:
        """Observations {agent: [D] float32} of a state."""
        return self._per_agent(self._env.observe(state, self.params))

    def _known(self, agent: str) -> str:
        if agent not in self.observation_spaces:
            raise ValueError(f"unknown agent {agent!r}; the agents are {agent_span(self.agents)}")
        return agent

    def _stacked(self, actions: dict[str, jax.Array]) -> jax.Array:
        check_actions(actions, self.agents)
        return jnp.stack([jnp.asarray(actions[agent], jnp.float32) for agent in self.agents])

    def _per_agent(self, values: jax.Array) -> dict[str, jax.Array]:
        return {agent: values[i] for i, agent in enumerate(self.agents)}

    def _rewards_dones_infos(
        self, reward: jax.Array, terminated: jax.Array, truncated: jax.Array,
        info: dict[str, jax.Array],
    ) -> tuple[dict, dict, dict]:
        done = terminated | truncated
        dones = {**dict.fromkeys(self.agents, done), "__all__": done}
        entries = {**info, "terminated": terminated, "truncated": truncated}
        entries.pop("final_observation", None)
        infos = {name: jnp.broadcast_to(value, (self.num_agents,))
                 for name, value in entries.items()}
        return self._per_agent(reward), dones, infos
