"""Training: the fused jitted program, the chunked runner and checkpoints."""

from uavdef_jax.training.program import (
    IterationMetrics,
    Trainer,
    TrainState,
    make_train,
    make_trainer,
)
from uavdef_jax.training.runner import RunResult, run_training

__all__ = ["IterationMetrics", "RunResult", "TrainState", "Trainer", "make_train",
           "make_trainer", "run_training"]
