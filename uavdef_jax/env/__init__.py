"""The UAV swarm defense simulator."""

from uavdef_jax.env.draws import ResetDraws, StepDraws, sample_reset_draws, sample_step_draws
from uavdef_jax.env.environment import UAVDefenseEnv, make, make_params
from uavdef_jax.env.params import EnvParams, validate_params
from uavdef_jax.env.reward import OUTCOME_NAMES
from uavdef_jax.env.state import EnvState

__all__ = [
    "OUTCOME_NAMES",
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
