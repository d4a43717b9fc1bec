"""uavdef_jax: a JAX-vectorised simulator of UAV-swarm cooperative defense."""

from uavdef_jax.env import (
    COLLISION_COURSE,
    ENEMY_DESTROYED,
    OUTCOME_NAMES,
    PURE_PURSUIT,
    RUNNING,
    TARGET_DESTROYED,
    TIMEOUT,
    UAV_CRASHED,
    EnvParams,
    EnvState,
    UAVDefenseEnv,
    make,
    make_params,
)

__all__ = [
    "COLLISION_COURSE",
    "ENEMY_DESTROYED",
    "OUTCOME_NAMES",
    "PURE_PURSUIT",
    "RUNNING",
    "TARGET_DESTROYED",
    "TIMEOUT",
    "UAV_CRASHED",
    "EnvParams",
    "EnvState",
    "UAVDefenseEnv",
    "make",
    "make_params",
]
__version__ = "0.1.0"
