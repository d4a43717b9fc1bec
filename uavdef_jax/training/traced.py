"""Hyperparameters that one compiled program can vary across its members.

A value that changes no shape and no control flow of the fused program (a
learning rate, gamma, a noise scale, a PER exponent...) can be a traced array:
members of a sweep that differ only in such values, and in their seeds, train
in one vmapped program (`TRACEABLE_FIELDS`). Every other field (layer sizes,
`num_envs`, the batch size, n-step, the replay kind...) shapes the program, so
members that differ there are compiled separately (`static_key` groups them).

The swept values reach a compiled program as one argument, a `Hyperparameters`
pytree (`stacked_values`); inside the program `with_values` puts them in the
config from which the members' trainer is built. Code that branches in Python
on such a value asks `uavdef_jax.tracing.is_concrete` first.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from typing import Any

import numpy as np
from flax import struct

from uavdef_jax.config import Config, computation_dict

# Dotted config fields the program reads only as numbers (traced inside a sweep).
TRACEABLE_FIELDS = (
    "agent.actor_lr", "agent.critic_lr", "agent.gamma", "agent.target_sliding_factor",
    "agent.target_update_period", "agent.noise_sigma_min", "agent.noise_sigma_max",
    "agent.noise_final_fraction", "agent.noise_correlation", "agent.critic_v_min",
    "agent.critic_v_max", "agent.reward_scale", "agent.max_grad_norm",
    "agent.lr_final_fraction", "agent.target_noise_sigma", "agent.target_noise_clip",
    "agent.actor_preactivation_penalty", "agent.policy_average",
    "agent.gae_lambda", "agent.clip_range", "agent.entropy_coef", "agent.value_coef",
    "agent.log_std_init",
    "replay.alpha", "replay.mu", "replay.b", "replay.beta_start", "replay.beta_end",
    "replay.priority_eps",
)
SEED_FIELD = "train.seed"


def field_value(config: Config, name: str):
    """The value of the dotted field `name` (``agent.gamma``) of `config`."""
    section, key = name.split(".")
    return getattr(getattr(config, section), key)


def static_key(config: Config) -> str:
    """What must be equal for two configs to train in one program: every field that
    is neither traceable nor the seed nor a storage field, as canonical JSON."""
    raw = computation_dict(config)
    for name in (*TRACEABLE_FIELDS, SEED_FIELD):
        section, key = name.split(".")
        raw[section].pop(key, None)  # computation_dict leaves out LATER_FIELDS at their defaults
    return json.dumps(raw, sort_keys=True)


def swept_fields(configs: Sequence[Config]) -> tuple[str, ...]:
    """The traceable fields whose values differ among `configs` (in `TRACEABLE_FIELDS` order)."""
    return tuple(name for name in TRACEABLE_FIELDS
                 if len({field_value(c, name) for c in configs}) > 1)


@struct.dataclass
class Hyperparameters:
    """The values of a program's swept fields, passed to it as one traced argument.

    `values` maps each swept dotted field (``agent.gamma``, one of
    `TRACEABLE_FIELDS`) to its value: [num_members] in the argument of a
    vmapped program (int32 for an int field, float32 otherwise), a scalar in a
    member's slice of it. Empty (`Hyperparameters()`) when only seeds differ.
    """

    values: dict[str, Any] = struct.field(default_factory=dict)

    @property
    def names(self) -> tuple[str, ...]:
        """The swept fields, in `TRACEABLE_FIELDS` order."""
        return tuple(name for name in TRACEABLE_FIELDS if name in self.values)


def stacked_values(configs: Sequence[Config], names: Sequence[str]) -> Hyperparameters:
    """The members' values of the fields `names`, [len(configs)] each (int32 or float32)."""
    values = {}
    for name in names:
        column = [field_value(c, name) for c in configs]
        dtype = np.int32 if isinstance(column[0], int) else np.float32
        values[name] = np.asarray(column, dtype)
    return Hyperparameters(values)


def with_values(config: Config, hyperparameters: Hyperparameters) -> Config:
    """`config` with its fields of `hyperparameters` set to their values (arrays, traced
    in a sweep).

    Not validated: the members were, as concrete configs, before they were stacked.
    """
    sections = {}
    for name, value in hyperparameters.values.items():
        section, key = name.split(".")
        sections.setdefault(section, {})[key] = value
    return dataclasses.replace(config, **{
        section: dataclasses.replace(getattr(config, section), **fields)
        for section, fields in sections.items()})
