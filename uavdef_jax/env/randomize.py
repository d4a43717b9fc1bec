"""Domain randomisation: every env slot draws its own `EnvParams` values at every reset.

A config's `env.randomize` maps traced `EnvParams` fields to distributions:

    env:
      randomize:
        enemy_speed: {uniform: [10.5, 17.5]}
        kill_prob_max: {uniform: [0.3, 0.85]}
        attack_cooldown: {choice: [2, 3, 4]}
        enemy_spawn_low: {choice: [[70, 70], [50, 50]]}   # a pair field: whole pairs
        enemy_spawn_high: {uniform: [[60, 60], [90, 90]]} # or each axis in its range

or draws whole registered scenarios (`uavdef_jax.scenarios`), each episode one of
them with all its overrides at once (the swarm size stays the config's):

    env:
      randomize:
        scenario: {choice: [paper-5uav-v1, hard-3uav-v1, low-kill-3uav-v1]}

`RandomizedEnv` has the API of `UAVDefenseEnv` (`reset`, `step`,
`step_without_reset`, `observe`); its state (`RandomizedState`) is the episode's
`EnvState` and the slot's drawn values, so a checkpoint holds them and a resumed
run continues the same draws. The values of a new episode are drawn from
`fold_in(key, RANDOMIZE_STREAM)` of the key that resets it, and the key itself goes
to the env unchanged: a range of zero width gives the fixed-parameter run exactly.
The swarm size and every static field stay fixed (they shape the program); the
action bounds are refused, because the learner scales its actions by them.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from uavdef_jax.checks import short_repr
from uavdef_jax.env.draws import StepDraws, sample_step_draws
from uavdef_jax.env.environment import StepResult, UAVDefenseEnv
from uavdef_jax.env.generator import initial_state
from uavdef_jax.env.params import FIELD_KINDS, EnvParams, convert_field, validate_params
from uavdef_jax.env.spaces import Box
from uavdef_jax.env.state import EnvState

RANDOMIZE_STREAM = 0x52  # fold_in constant of the draws of an episode's values
UNIFORM, CHOICE = "uniform", "choice"
SCENARIO = "scenario"  # the entry that draws whole registered scenarios
# Traced fields the learner reads outside the env: its actions are scaled by the bounds.
FIXED_FIELDS = ("accel_tangential_max", "accel_normal_max")
MAX_CORNERS = 4096  # corners of the declared box validated as env params


class RandomizationError(ValueError):
    """An `env.randomize` entry is invalid; the message names the field."""


@dataclasses.dataclass(frozen=True)
class FieldDistribution:
    """Where one field's values come from: `uniform` between `values[0]` and `values[1]`
    (each axis of a pair field on its own), or a `choice` among `values` (whole values)."""

    name: str
    kind: str
    values: tuple[Any, ...]

    @property
    def integer(self) -> bool:
        """Whether the field is an int field (its values are int32)."""
        return FIELD_KINDS[self.name] == "int"

    def draw(self, key: jax.Array) -> jax.Array:
        """One value of the field (float32 [] or [2], int32 [] for an int field)."""
        table = jnp.asarray(self.values, jnp.int32 if self.integer else jnp.float32)
        if self.kind == CHOICE:
            return table[jax.random.randint(key, (), 0, len(self.values))]
        u = jax.random.uniform(key, table.shape[1:], jnp.float32)
        return table[0] + u * (table[1] - table[0])

    def spec(self) -> dict[str, tuple[Any, ...]]:
        """The entry as a config holds it: ``{kind: values}``."""
        return {self.kind: self.values}

    @property
    def constant(self) -> Any:
        """The field's one value when the distribution has a single one, else None."""
        distinct = {hashable(value) for value in self.values}
        return self.values[0] if len(distinct) == 1 else None

    def corners(self) -> tuple[Any, ...]:
        """The values at which the field's constraints are extreme (bounds or choices)."""
        if self.kind == CHOICE or FIELD_KINDS[self.name] != "pair":
            return self.values
        low, high = self.values
        return tuple(itertools.product(*zip(low, high, strict=True)))


@dataclasses.dataclass(frozen=True)
class ScenarioChoice:
    """Each episode one of `names` (registered scenarios), with every field that any of
    them overrides set at once: `rows[i]` holds scenario i's values of `fields`."""

    names: tuple[str, ...]
    fields: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]

    name = SCENARIO

    def draw(self, key: jax.Array) -> dict[str, jax.Array]:
        """The values of one drawn scenario, by field."""
        index = jax.random.randint(key, (), 0, len(self.names))
        return {name: jnp.asarray([row[column] for row in self.rows],
                                  jnp.int32 if FIELD_KINDS[name] == "int" else jnp.float32
                                  )[index] for column, name in enumerate(self.fields)}

    def spec(self) -> dict[str, tuple[str, ...]]:
        """The entry as a config holds it: ``{choice: names}``."""
        return {CHOICE: self.names}

    @property
    def constant(self) -> dict[str, Any] | None:
        """The one scenario's values when a single one is listed, else None."""
        return dict(zip(self.fields, self.rows[0], strict=True)) if len(self.rows) == 1 else None

    def corners(self) -> tuple[dict[str, Any], ...]:
        """Every listed scenario's values (the only points drawn)."""
        return tuple(dict(zip(self.fields, row, strict=True)) for row in self.rows)


def _scenario_choice(spec: Any, base: EnvParams | None) -> ScenarioChoice:
    """The `ScenarioChoice` of the entry ``scenario: {choice: [names]}``."""
    from uavdef_jax.scenarios import SCENARIOS

    where = f"env.randomize.{SCENARIO}"
    names = spec.get(CHOICE) if isinstance(spec, Mapping) and set(spec) == {CHOICE} else None
    if (not isinstance(names, (list, tuple)) or not names
            or not all(isinstance(n, str) and n in SCENARIOS for n in names)):
        raise RandomizationError(f"{where}={short_repr(spec)} is invalid: expected {{choice: "
                                 f"[scenario names]}}, each of {list(SCENARIOS)}")
    fields = tuple(sorted({f for n in names for f in SCENARIOS[n].overrides
                           if f in _traced_fields()}))
    scenarios = {n: SCENARIOS[n].make_params() for n in names}
    if base is not None:
        for n, params in scenarios.items():
            static = [f for f in SCENARIOS[n].overrides if f not in _traced_fields()
                      and getattr(params, f) != getattr(base, f)]
            if static:
                raise RandomizationError(
                    f"{where}: scenario {n!r} sets {static[0]}={getattr(params, static[0])!r} "
                    f"but the config runs {getattr(base, static[0])!r}: it shapes the program, "
                    f"so every slot must share it; leave {n!r} out")
    rows = tuple(tuple(hashable(getattr(scenarios[n], f)) for f in fields) for n in names)
    return ScenarioChoice(tuple(names), fields, rows)


def hashable(value: Any) -> Any:
    """A hashable form of a field value (a pair becomes a tuple)."""
    return tuple(value) if isinstance(value, (list, tuple)) else value


def _traced_fields() -> list[str]:
    return [f.name for f in dataclasses.fields(EnvParams) if f.metadata.get("pytree_node", True)]


def parse_field(name: Any, spec: Any, base: EnvParams | None = None
                ) -> FieldDistribution | ScenarioChoice:
    """The distribution of one `env.randomize` entry (`base`: the config's params, to
    check a scenario choice's static fields against); RandomizationError naming it."""
    if name == SCENARIO:
        return _scenario_choice(spec, base)
    where = f"env.randomize.{name}"
    if name not in _traced_fields() or name in FIXED_FIELDS:
        allowed = [n for n in _traced_fields() if n not in FIXED_FIELDS]
        reason = (f"{name} is fixed (the learner scales its actions by it)"
                  if name in FIXED_FIELDS else "not a traced EnvParams field (the static "
                  "ones, num_uavs among them, shape the program)")
        raise RandomizationError(f"{where} is invalid: {reason}; randomise one of {allowed}")
    if not isinstance(spec, Mapping) or len(spec) != 1 or next(iter(spec)) not in (UNIFORM,
                                                                                  CHOICE):
        raise RandomizationError(f"{where}={short_repr(spec)} is invalid: expected "
                                 f"{{uniform: [low, high]}} or {{choice: [values]}}")
    kind, args = next(iter(spec.items()))
    if not isinstance(args, (list, tuple)) or not args or (kind == UNIFORM and len(args) != 2):
        expected = "[low, high]" if kind == UNIFORM else "a non-empty list of values"
        raise RandomizationError(f"{where}.{kind}={short_repr(args)} is invalid: expected "
                                 f"{expected}")
    field_kind = FIELD_KINDS[name]
    if kind == UNIFORM and field_kind == "int":
        raise RandomizationError(f"{where}.uniform is invalid: {name} is an integer field; "
                                 f"give its values as {{choice: [...]}}")
    try:
        values = tuple(convert_field(name, field_kind, value) for value in args)
    except ValueError as error:
        raise RandomizationError(f"{where}.{kind}: {error}") from None
    if kind == UNIFORM and not np.all(np.asarray(values[0]) <= np.asarray(values[1])):
        raise RandomizationError(f"{where}.uniform={short_repr(args)} is invalid: expected "
                                 f"low <= high")
    return FieldDistribution(str(name), kind, values)


Distribution = FieldDistribution | ScenarioChoice


def parse_randomization(raw: Any, base: EnvParams | None = None) -> tuple[Distribution, ...]:
    """Every entry of an `env.randomize` mapping, in its order; a field set both by an
    entry and by a drawn scenario is refused."""
    if not isinstance(raw, Mapping):
        raise RandomizationError(f"env.randomize={short_repr(raw)} is invalid: expected a "
                                 f"mapping of EnvParams fields to distributions")
    distributions = tuple(parse_field(name, spec, base) for name, spec in raw.items())
    drawn = {f for d in distributions if isinstance(d, ScenarioChoice) for f in d.fields}
    twice = sorted(drawn & set(raw))
    if twice:
        raise RandomizationError(f"env.randomize.{twice[0]} is invalid: the drawn scenarios "
                                 f"set it too; give it in one of the two")
    return distributions


def _corner_values(distribution: Distribution, corner: Any) -> dict[str, Any]:
    if isinstance(distribution, ScenarioChoice):
        return corner
    return {distribution.name: corner}


def check_corners(params: EnvParams, fields: tuple[Distribution, ...]) -> None:
    """Every corner of the declared box must be valid params (`validate_params`): the
    env's constraints are bounds, orderings and monotone or convex in each field, so
    then every value drawn inside the box is valid too."""
    corners = math.prod(len(field.corners()) for field in fields)
    if corners > MAX_CORNERS:
        raise RandomizationError(f"env.randomize has {corners} corners, more than the "
                                 f"{MAX_CORNERS} checked; randomise fewer fields or values")
    for corner in itertools.product(*(field.corners() for field in fields)):
        values = {name: value for field, point in zip(fields, corner, strict=True)
                  for name, value in _corner_values(field, point).items()}
        try:
            validate_params(params.replace(**values))
        except ValueError as error:
            raise RandomizationError(f"env.randomize: the corner {values} gives invalid "
                                     f"params: {error}; narrow the ranges") from None


@struct.dataclass
class RandomizedState:
    """One env slot: its episode and the params values it drew for it."""

    env: EnvState
    values: dict[str, jax.Array]  # field -> [] or [2], the episode's values


@dataclasses.dataclass(frozen=True)
class RandomizedEnv:
    """`UAVDefenseEnv` whose every episode draws `fields`' values (hashable: a static
    jit argument, equal when the distributions are)."""

    fields: tuple[Distribution, ...]
    base: UAVDefenseEnv = dataclasses.field(default_factory=UAVDefenseEnv)

    def draw_values(self, key: jax.Array) -> dict[str, jax.Array]:
        """The values of a new episode by field, from the key that resets it."""
        stream = jax.random.fold_in(key, RANDOMIZE_STREAM)
        keys = jax.random.split(stream, len(self.fields))
        values = {}
        for field, field_key in zip(self.fields, keys, strict=True):
            drawn = field.draw(field_key)
            values.update(drawn if isinstance(field, ScenarioChoice) else {field.name: drawn})
        return values

    def episode_params(self, params: EnvParams, values: Mapping[str, jax.Array]) -> EnvParams:
        """`params` with an episode's drawn values; a field of a single value (a range of
        zero width, one scenario) takes it as a constant, as the fixed-parameter env
        does, so that the compiled arithmetic and its rounding are the same."""
        chosen = {}
        for field in self.fields:
            constant = field.constant
            names = field.fields if isinstance(field, ScenarioChoice) else (field.name,)
            if constant is None:
                chosen.update({name: values[name] for name in names})
            else:
                chosen.update(constant if isinstance(field, ScenarioChoice)
                              else {field.name: constant})
        return params.replace(**chosen)

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, RandomizedState]:
        """`UAVDefenseEnv.reset` with freshly drawn values: obs [N, D], the state."""
        values = self.draw_values(key)
        obs, state = self.base.reset(key, self.episode_params(params, values))
        return obs, RandomizedState(state, values)

    def step(self, key: jax.Array, state: RandomizedState, action: jax.Array,
             params: EnvParams) -> StepResult:
        """`UAVDefenseEnv.step`; an episode that ends is replaced by one with new values
        (drawn from `key`), and "final_observation" is observed with the ended one's."""
        current = self.episode_params(params, state.values)
        draws = sample_step_draws(key, current)
        if all(field.constant is not None for field in self.fields):
            # Nothing to draw: the fixed env's own step, so that its rounding is the same.
            obs, env, rewards, terminated, truncated, info = self.base.step_with_draws(
                state.env, action, draws, current)
            return obs, RandomizedState(env, state.values), rewards, terminated, truncated, info
        _, stepped, rewards, terminated, truncated, info = self.base.step_without_reset(
            state.env, action, draws, current)
        done = terminated | truncated
        values = jax.tree.map(lambda new, old: jnp.where(done, new, old),
                              self.draw_values(key), state.values)
        fresh = initial_state(draws.reset, self.episode_params(params, values),
                              state.env.episode_index + 1)
        next_env = jax.tree.map(lambda a, b: jnp.where(done, a, b), fresh, stepped)

        def observe(env_state, episode_values):
            return self.base.observe(env_state, self.episode_params(params, episode_values))

        # Both observations in one batched call, as `UAVDefenseEnv.step_with_draws` makes them.
        pair = jax.tree.map(lambda a, b: jnp.stack([a, b]), (stepped, state.values),
                            (next_env, values))
        final_obs, next_obs = jax.vmap(observe)(*pair)
        info = {**info, "final_observation": final_obs}
        return next_obs, RandomizedState(next_env, values), rewards, terminated, truncated, info

    def step_without_reset(self, state: RandomizedState, action: jax.Array, draws: StepDraws,
                           params: EnvParams) -> StepResult:
        """`UAVDefenseEnv.step_without_reset` under the episode's values."""
        obs, env, rewards, terminated, truncated, info = self.base.step_without_reset(
            state.env, action, draws, self.episode_params(params, state.values))
        return obs, RandomizedState(env, state.values), rewards, terminated, truncated, info

    def observe(self, state: RandomizedState, params: EnvParams) -> jax.Array:
        """The observation [N, D] under the episode's values."""
        return self.base.observe(state.env, self.episode_params(params, state.values))

    def observation_space(self, params: EnvParams) -> Box:
        """The fixed env's observation space (the drawn values change no shape)."""
        return self.base.observation_space(params)

    def action_space(self, params: EnvParams) -> Box:
        """The fixed env's action space (the action bounds are never drawn)."""
        return self.base.action_space(params)


def make_env(randomize: Mapping[str, Any]) -> UAVDefenseEnv | RandomizedEnv:
    """The env of a config's `env.randomize` (checked by the config): `UAVDefenseEnv`
    when it is empty."""
    if not randomize:
        return UAVDefenseEnv()
    return RandomizedEnv(parse_randomization(randomize))
