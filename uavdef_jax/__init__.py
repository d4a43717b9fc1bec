"""uavdef_jax: a JAX-vectorised simulator of UAV-swarm cooperative defense."""

from uavdef_jax.env import EnvParams, EnvState, UAVDefenseEnv, make, make_params

__all__ = ["EnvParams", "EnvState", "UAVDefenseEnv", "make", "make_params"]
__version__ = "0.1.0"
