"""The env behind other libraries' APIs: JaxMARL, gymnax, PettingZoo (README, "Adapters").

- `JaxMARLEnv` (`uavdef_jax.adapters.jaxmarl`): JaxMARL's multi-agent API, dicts keyed
  by agent ``uav_0 ... uav_{N-1}``; needs no JaxMARL.
- `GymnaxEnv` (`uavdef_jax.adapters.gymnax`): the swarm as one gymnax env with a scalar
  team reward, for gymnax's wrappers; needs gymnax.
- `UAVDefenseParallelEnv` (`uavdef_jax.adapters.pettingzoo`): a PettingZoo
  `ParallelEnv`, NumPy in and out; needs pettingzoo.

The last two are imported on first access, so that importing this package needs
neither gymnax nor pettingzoo.
"""

from __future__ import annotations

import importlib
from typing import Any

from uavdef_jax.adapters.agents import agent_names
from uavdef_jax.adapters.jaxmarl import JaxMARLEnv

_LAZY = {"GymnaxEnv": "uavdef_jax.adapters.gymnax",
         "UAVDefenseParallelEnv": "uavdef_jax.adapters.pettingzoo"}

__all__ = ["GymnaxEnv", "JaxMARLEnv", "UAVDefenseParallelEnv", "agent_names"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
