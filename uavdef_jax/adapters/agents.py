"""What the adapters share: agent names, one UAV's space bounds, checks of an actions dict.

Agent ``uav_i`` is UAV ``i``: row ``i`` of the env's ``[N, ...]`` observations,
actions and rewards.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from uavdef_jax.env.spaces import Box

ACTION_SIZE = 2  # (a_par, a_perp) in units/s^2


def agent_names(num_uavs: int) -> list[str]:
    """``["uav_0", ..., "uav_{num_uavs - 1}"]``."""
    return [f"uav_{i}" for i in range(num_uavs)]


def agent_bounds(space: Box) -> tuple[np.ndarray, np.ndarray]:
    """(low, high), float32, of one UAV: row 0 of a native [N, ...] space of the env
    (`env.observation_space(params)`: [D], unbounded; `env.action_space(params)`: [2])."""
    return np.asarray(space.low[0], np.float32), np.asarray(space.high[0], np.float32)


def check_actions(actions: Any, agents: Sequence[str]) -> None:
    """Raise unless `actions` maps every name of `agents`, and no other, to a [2] action.

    Shapes are read with `np.shape`, so arrays, JAX tracers and lists all pass.

    Raises:
        TypeError: `actions` is not a mapping.
        ValueError: a missing or unknown agent name, or an action not of shape (2,).
    """
    if not isinstance(actions, Mapping):
        raise TypeError(f"actions must be a dict {{agent name: action [2]}}, "
                        f"got {type(actions).__name__}")
    missing = [agent for agent in agents if agent not in actions]
    unknown = sorted(str(name) for name in set(actions) - set(agents))
    if unknown:
        raise ValueError(f"actions has unknown agent name(s) {unknown}; "
                         f"the agents are {agent_span(agents)}")
    if missing:
        raise ValueError(f"actions is missing agent(s) {missing}: each of the {len(agents)} "
                         f"agents ({agent_span(agents)}) acts every step")
    for agent in agents:
        shape = np.shape(actions[agent])
        if shape != (ACTION_SIZE,):
            raise ValueError(f"the action of {agent} has shape {shape}; expected "
                             f"({ACTION_SIZE},) = (a_par, a_perp) in units/s^2 for one episode "
                             f"(vmap over episodes)")


def agent_span(agents: Sequence[str]) -> str:
    """``"uav_0 ... uav_4"``: the agent names in short, for messages."""
    return agents[0] if len(agents) == 1 else f"{agents[0]} ... {agents[-1]}"
