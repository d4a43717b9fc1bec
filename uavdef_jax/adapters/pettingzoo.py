"""The env as a PettingZoo `ParallelEnv`, NumPy in and out, for users outside JAX.

How the env maps onto the API:
- `possible_agents` are ``uav_0 ... uav_{N-1}``; an observation is float32 [D] (34 by
  default) and an action float32 [2] (a_par, a_perp in units/s^2, clipped to
  `action_space(agent)`), both gymnasium `Box` spaces, one object per agent;
- `rewards[agent]` is that UAV's own reward (the native per-UAV reward);
- the swarm's episode ends as a whole: every agent's termination is the native
  `terminated` (enemy destroyed, target destroyed, a UAV crashed) and every
  truncation the native `truncated` (timeout), and then `agents` is emptied. There
  is no auto-reset: call `reset` again;
- `infos[agent]` holds the native info entries as Python scalars, the per-UAV ones
  (crashed, fired, kills) that agent's: outcome (0 running, 1 enemy destroyed, 2
  target destroyed, 3 crash, 4 timeout), guidance, episode_length, episode_index,
  invalid_actions;
- `reset(seed=s)` restarts the key chain at `jax.random.key(s)` (each reset and step
  splits off its key), so the same seed and actions replay the same episode; s is an
  integer in [0, 2**32) (a `ValueError` otherwise: JAX would keep its low 32 bits);
  `reset()` without a seed continues the chain, or starts it from OS entropy;
  `options` is accepted and unused;
- `render()` (with ``render_mode="rgb_array"``) returns the episode so far drawn
  top-down, uint8 [H, W, 3]: the field, the target, the enemy, each UAV's track,
  shots and attack circle (`uavdef_jax.viz.trajectory_image`).

Reset and step are jitted once per swarm shape, shared by all instances.
"""

from __future__ import annotations

from typing import Any

import gymnasium
import jax
import numpy as np

from uavdef_jax.adapters.agents import (
    agent_bounds,
    agent_names,
    agent_span,
    check_actions,
)
from uavdef_jax.checks import check_seed
from uavdef_jax.env.draws import sample_step_draws
from uavdef_jax.env.environment import StepResult, UAVDefenseEnv, make
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.state import EnvState
from uavdef_jax.evaluation.rollouts import Trajectory
from uavdef_jax.viz.trajectory import trajectory_image

try:
    from pettingzoo import ParallelEnv
except ImportError as error:
    raise ImportError("uavdef_jax.adapters.pettingzoo needs pettingzoo "
                      "(pip install 'pettingzoo>=1.28,<2', or the project's dev extra)") from error

RENDER_MODES = ("rgb_array",)


@jax.jit
def _reset(key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
    return UAVDefenseEnv().reset(key, params)


@jax.jit
def _step(key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams) -> StepResult:
    """The native step without auto-reset; the same key gives the same step as `env.step`."""
    return UAVDefenseEnv().step_without_reset(state, action, sample_step_draws(key, params),
                                              params)


class UAVDefenseParallelEnv(ParallelEnv):
    """UAV swarm defense as a PettingZoo `ParallelEnv` (see the module doc).

    Args:
        num_uavs: swarm size N, 1..64.
        render_mode: None or ``"rgb_array"``.
        **param_overrides: any `EnvParams` field (`uavdef_jax.make`).

    Raises:
        ValueError: an invalid `num_uavs`, override or render mode (the message names it).
    """

    metadata = {"name": "uav_defense_v0", "render_modes": list(RENDER_MODES), "render_fps": 10}

    def __init__(self, num_uavs: int = 5, render_mode: str | None = None,
                 **param_overrides: Any) -> None:
        if render_mode is not None and render_mode not in RENDER_MODES:
            raise ValueError(f"render_mode={render_mode!r} is invalid: allowed None or one of "
                             f"{RENDER_MODES}")
        env, self.params = make(num_uavs, **param_overrides)
        self.render_mode = render_mode
        self.possible_agents = agent_names(num_uavs)
        self.agents: list[str] = []
        self._observation_spaces = {agent: gymnasium.spaces.Box(
            *agent_bounds(env.observation_space(self.params)), dtype=np.float32)
            for agent in self.possible_agents}
        self._action_spaces = {agent: gymnasium.spaces.Box(
            *agent_bounds(env.action_space(self.params)), dtype=np.float32)
            for agent in self.possible_agents}
        self._key: jax.Array | None = None
        self._state: EnvState | None = None
        self._frames: list[dict[str, np.ndarray]] = []
        self._outcome = 0

    def observation_space(self, agent: str) -> gymnasium.spaces.Box:
        """float32 [D] (D = 10 + 8k, 34 by default), unbounded; the same object each call."""
        return self._observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> gymnasium.spaces.Box:
        """float32 [2], (a_par, a_perp) within +-(2, 1) units/s^2 by default; the same
        object each call."""
        return self._action_spaces[self._known(agent)]

    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict]]:
        """Start an episode: observations {agent: float32 [D]} and infos {agent: {}}."""
        if seed is not None or self._key is None:
            self._key = jax.random.key(_entropy_seed() if seed is None else check_seed(seed))
        self._key, reset_key = jax.random.split(self._key)
        obs, self._state = _reset(reset_key, self.params)
        self.agents = list(self.possible_agents)
        self._frames = [self._frame(self._state, np.zeros(len(self.agents), bool))]
        self._outcome = 0
        return self._per_agent(obs, self.agents), {agent: {} for agent in self.agents}

    def step(self, actions: dict[str, Any]) -> tuple[dict, dict, dict, dict, dict]:
        """One step of every agent.

        Args:
            actions: {agent: (a_par, a_perp) in units/s^2, array-like of shape (2,)}
                for every agent in `agents`.

        Returns:
            observations {agent: float32 [D]}, rewards {agent: float},
            terminations {agent: bool}, truncations {agent: bool}, infos {agent: dict}.

        Raises:
            RuntimeError: no episode is running (call `reset`).
            TypeError / ValueError: a bad actions dict (names the problem).
        """
        if not self.agents:
            raise RuntimeError("step() needs a running episode: call reset() first (the "
                               "previous episode ended, or none was started)")
        check_actions(actions, self.agents)
        action = np.stack([np.asarray(actions[agent], np.float32) for agent in self.agents])
        self._key, step_key = jax.random.split(self._key)
        obs, self._state, reward, terminated, truncated, info = jax.device_get(
            _step(step_key, self._state, action, self.params))
        self._frames.append(self._frame(self._state, info["fired"]))
        self._outcome = int(info["outcome"])
        agents = self.agents
        if terminated or truncated:
            self.agents = []
        return (self._per_agent(obs, agents),
                {agent: float(reward[i]) for i, agent in enumerate(agents)},
                dict.fromkeys(agents, bool(terminated)),
                dict.fromkeys(agents, bool(truncated)),
                {agent: _agent_info(info, i) for i, agent in enumerate(agents)})

    def render(self) -> np.ndarray | None:
        """The episode so far, uint8 [H, W, 3] (``render_mode="rgb_array"``); None without
        a render mode (with gymnasium's warning, as PettingZoo's environments do)."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() was called without a render_mode; make the env "
                                  "with render_mode='rgb_array'")
            return None
        if not self._frames:
            raise RuntimeError("render() needs an episode: call reset() first")
        frames = {name: np.stack([frame[name] for frame in self._frames])
                  for name in self._frames[0]}
        return trajectory_image(Trajectory(
            uav_pos=frames["uav_pos"], enemy_pos=frames["enemy_pos"],
            target_pos=frames["target_pos"], fired=frames["fired"], outcome=self._outcome,
            guidance=int(self._state.guidance), attack_radius=float(self.params.attack_radius),
            field_size=float(self.params.field_size)))

    def close(self) -> None:
        """Nothing to release (no window, no process)."""

    def _known(self, agent: str) -> str:
        if agent not in self._observation_spaces:
            raise ValueError(f"unknown agent {agent!r}; the agents are "
                             f"{agent_span(self.possible_agents)}")
        return agent

    @staticmethod
    def _per_agent(obs: Any, agents: list[str]) -> dict[str, np.ndarray]:
        """{agent: float32 [D]}, rows of a writable copy of obs [N, D]."""
        obs = np.array(obs, np.float32)
        return {agent: obs[i] for i, agent in enumerate(agents)}

    @staticmethod
    def _frame(state: EnvState, fired: np.ndarray) -> dict[str, np.ndarray]:
        return {"uav_pos": np.asarray(state.uav_pos), "enemy_pos": np.asarray(state.enemy_pos),
                "target_pos": np.asarray(state.target_pos), "fired": np.asarray(fired, bool)}


def _agent_info(info: dict[str, np.ndarray], index: int) -> dict[str, int | bool]:
    """One agent's infos: scalar entries as they are, per-UAV entries at `index`."""
    return {name: (value if value.ndim == 0 else value[index]).item()
            for name, value in info.items()}


def _entropy_seed() -> int:
    return int(np.random.SeedSequence().generate_state(1)[0])
