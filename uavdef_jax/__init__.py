"""uavdef_jax: a JAX-vectorised simulator of UAV-swarm cooperative defense.

The top level re-exports the public API of `uavdef_jax.env` (`make`, `EnvParams`,
`EnvState`, `UAVDefenseEnv`, the outcome and guidance codes, the draw samplers), and
`uavdef_jax.scenarios` is the registry of named scenarios that `make("<name>")` builds.
"""

from uavdef_jax import env as _env
from uavdef_jax import scenarios
from uavdef_jax.env import *  # noqa: F403  (the env's __all__ is the public API)

__all__ = [*_env.__all__, "scenarios"]
__version__ = "0.1.0"
