"""uavdef_jax: a JAX-vectorised simulator of UAV-swarm cooperative defense.

The top level re-exports the public API of `uavdef_jax.env` (`make`, `EnvParams`,
`EnvState`, `UAVDefenseEnv`, the outcome and guidance codes, the draw samplers).
"""

from uavdef_jax import env as _env
from uavdef_jax.env import *  # noqa: F403  (the env's __all__ is the public API)

__all__ = list(_env.__all__)
__version__ = "0.1.0"
