"""Numbers known while a program is built, and numbers traced inside it.

Inside a sweep's compiled program the swept hyperparameters are traced arrays
(`uavdef_jax.training.traced.Hyperparameters`); everywhere else a config's
numbers are concrete. Code that branches in Python on such a number (a shortcut
for 0, a check of its range) asks `is_concrete` first: a traced value was
validated in its member's config before the members were stacked, and takes the
general branch, which computes the same numbers as the shortcut.
"""

from __future__ import annotations

from typing import Any

import jax


def is_concrete(value: Any) -> bool:
    """Whether `value` is known while the program is built (a Python or NumPy number,
    an array outside a trace), not an array traced inside it: Python may branch on it."""
    return not isinstance(value, jax.core.Tracer)
