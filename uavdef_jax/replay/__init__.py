"""Replay buffers for off-policy training: prioritised (PER) and uniform, one interface.

`make_prioritised_replay` and `make_uniform_replay` return a `Replay` of pure functions
(`init`, `add`, `sample`, `update_priorities`) over a `ReplayState` pytree; `sample` returns a
`ReplaySample`. Both are rings over the same state (`uavdef_jax.replay.ring`); the item
they store in training is a `Transition`. `select_by_priority` is the staging filter
(priority-weighted selection without replacement). `uavdef_jax.replay.sum_tree` is the sum
tree behind the prioritised one.
"""

from uavdef_jax.replay.prioritised import make_prioritised_replay
from uavdef_jax.replay.ring import Replay, ReplaySample, ReplayState
from uavdef_jax.replay.staging import select_by_priority
from uavdef_jax.replay.transition import Transition
from uavdef_jax.replay.uniform import make_uniform_replay

__all__ = [
    "Replay",
    "ReplaySample",
    "ReplayState",
    "Transition",
    "make_prioritised_replay",
    "make_uniform_replay",
    "select_by_priority",
]
