"""The UAV swarm defense simulator."""

from uavdef_jax.env.draws import ResetDraws, StepDraws, sample_reset_draws, sample_step_draws
from uavdef_jax.env.dynamics import COLLISION_COURSE, PURE_PURSUIT
from uavdef_jax.env.environment import UAVDefenseEnv, make, make_params
from uavdef_jax.env.params import EnvParams, validate_params
from uavdef_jax.env.reward import (
    ENEMY_DESTROYED,
    OUTCOME_NAMES,
    RUNNING,
    TARGET_DESTROYED,
    TIMEOUT,
    UAV_CRASHED,
)
from uavdef_jax.env.state import EnvState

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
    "ResetDraws",
    "StepDraws",
    "UAVDefenseEnv",
    "make",
    "make_params",
    "sample_reset_draws",
    "sample_step_draws",
    "validate_params",
]
