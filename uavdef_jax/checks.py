"""Checks of user-given values shared by the config, the env params, sweeps and commands.

Numbers the arrays cannot hold (float32 overflow, seeds beyond JAX's 32 bits),
reprs that stay short in error messages, and the size of a loaded YAML tree (an
alias used many times expands a small file into a huge tree).
"""

from __future__ import annotations

import math
import numbers
import re
import reprlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

FLOAT32_MAX = float(np.finfo(np.float32).max)  # 3.4028235e38
FLOAT32_SMALLEST = float(np.finfo(np.float32).smallest_subnormal)  # 1.4e-45
INT32_MAX = 2**31 - 1
# `jax.random.key(seed)` in JAX's default 32-bit mode keeps only a seed's low 32 bits
# (jax 0.10, threefry2x32): key(2**32) is key(0) and key(-1) is key(2**32 - 1); from
# 2**63 on it raises OverflowError. The seeds below this limit are the ones whose keys
# all differ.
SEED_LIMIT = 2**32
SEED_RANGE = "an integer in [0, 2**32)"
SEED_REASON = "JAX keeps a seed's low 32 bits, so a larger seed would repeat a smaller one's draws"
MESSAGE_REPR_CHARS = 80  # what an error message prints of a value, at most
# YAML 1.1 (PyYAML) reads a number with an exponent as a string unless it has both a dot
# and the exponent's sign: "5e-2", "1.0e5" and "1E+6" are strings, "5.0e-2" is a float.
YAML_EXPONENT = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)[eE][-+]?\d+")


class _ShortRepr(reprlib.Repr):
    """reprlib's bounded repr, also for integers too long for `str` (over 4300 digits)."""

    def repr_int(self, x: int, level: int) -> str:
        if x.bit_length() > 4 * self.maxlong:
            return f"<an integer of {int(x.bit_length() * math.log10(2)) + 1} digits>"
        return super().repr_int(x, level)


_SHORT = _ShortRepr()
_SHORT.maxlevel = 3
_SHORT.maxstring = _SHORT.maxother = _SHORT.maxlong = 2 * MESSAGE_REPR_CHARS  # then cut with "…"
_SHORT.maxlist = _SHORT.maxtuple = _SHORT.maxdict = _SHORT.maxset = 8


def short_repr(value: Any, limit: int = MESSAGE_REPR_CHARS) -> str:
    """`repr(value)` for an error message: at most `limit` characters, cut with "…".

    Safe for anything a YAML file loads: deep or self-referencing containers,
    strings of megabytes, integers of thousands of digits.
    """
    text = _SHORT.repr(value)
    return text if len(text) <= limit else text[:limit - 1] + "…"


def parse_number(value: Any) -> int | float | None:
    """`value` as a Python int or float, or None if it is not a number.

    Numbers are ints and floats (NumPy's too), never booleans. A string is a
    number only as YAML 1.1 misreads one (`YAML_EXPONENT`: "5e-2" is 0.05).
    """
    if isinstance(value, str):
        return float(value) if YAML_EXPONENT.fullmatch(value) else None
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, numbers.Integral):
        return int(value)
    if isinstance(value, numbers.Real):
        return float(value)
    return None


def float32_problem(number: int | float) -> str | None:
    """Why `number` cannot be a float32 array element (None if it can).

    NaN and infinities, magnitudes above 3.4e38 (they become inf) and nonzero
    magnitudes below 1.4e-45 (they become 0).
    """
    if number != number or number in (math.inf, -math.inf):
        return "expected a finite number"
    if abs(number) > FLOAT32_MAX:
        return "expected a finite float32 number, |x| <= 3.4e38"
    if number and abs(number) < FLOAT32_SMALLEST / 2:
        return "expected 0 or a float32 number, |x| >= 1.4e-45 (smaller ones round to 0)"
    return None


def _is_seed(value: Any) -> bool:
    return (isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))
            and 0 <= value < SEED_LIMIT)


def check_seed(value: Any, name: str = "seed") -> int:
    """`value` as a PRNG seed, an integer in [0, 2**32); ValueError naming `name` if not."""
    if not _is_seed(value):
        raise ValueError(f"{name}={short_repr(value)} is invalid: expected {SEED_RANGE} "
                         f"({SEED_REASON})")
    return int(value)


def check_seeds(values: Any, name: str = "seeds") -> tuple[int, ...]:
    """A non-empty list of distinct seeds (`check_seed` each); ValueError naming `name`."""
    if (not isinstance(values, Sequence) or isinstance(values, str) or not values
            or not all(map(_is_seed, values)) or len(set(values)) != len(values)):
        raise ValueError(f"{name}={short_repr(values)} is invalid: give distinct seeds, each "
                         f"{SEED_RANGE} ({SEED_REASON})")
    return tuple(int(v) for v in values)


def tree_problem(tree: Any, max_values: int, max_depth: int) -> str | None:
    """Why a loaded YAML tree is too large (None if it is not).

    Every key, value and item counts, an alias each time it is used (as code
    that copies or prints the tree sees it), and the count stops at
    `max_values`: a tree that aliases expand exponentially costs O(max_values),
    as does a self-referencing one. `max_depth` bounds the nesting.
    """
    stack = [(tree, 1)]
    count = 0
    while stack:
        node, depth = stack.pop()
        count += 1
        if count > max_values:
            return (f"holds more than {max_values} values (keys, values and list items, "
                    f"an alias counted each time it is used)")
        if depth > max_depth:
            return f"nests values more than {max_depth} levels deep"
        if isinstance(node, Mapping):
            stack.extend((child, depth + 1) for item in node.items() for child in item)
        elif isinstance(node, (list, tuple)):
            stack.extend((child, depth + 1) for child in node)
    return None
