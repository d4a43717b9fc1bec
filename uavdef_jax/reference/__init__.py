"""Independent plain-NumPy reference implementation of the model (the JAX env's test oracle)."""

from uavdef_jax.reference.numpy_env import (
    NumpyReferenceEnv,
    RefState,
    ResetDrawsNP,
    StepDrawsNP,
    sample_reset_draws,
    sample_step_draws,
)

__all__ = [
    "NumpyReferenceEnv",
    "RefState",
    "ResetDrawsNP",
    "StepDrawsNP",
    "sample_reset_draws",
    "sample_step_draws",
]
