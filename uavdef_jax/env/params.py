"""Environment parameters: every constant of the model, with its units.

`EnvParams` is a frozen pytree. Its array leaves may be traced (so `vmap` over
params is domain randomisation); fields that define shapes or select code paths
are static (`pytree_node=False`) and must match across a vmapped batch.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from types import MappingProxyType
from typing import Any

import numpy as np
from flax import struct

from uavdef_jax.checks import FLOAT32_MAX, float32_problem, parse_number, short_repr

OBSERVATION_MODES = ("paper", "egocentric")
REWARD_MODES = ("team", "shooter")
MAX_UAVS = 64
# The most cycles of an episode and of a shot's cooldown: 2**20 cycles of 0.1 s are 29 hours
# (an episode is 400); the step counters are int32 and one iteration sums the episode
# lengths of all its env slots into an int32.
MAX_CYCLES = 2**20
OWN_OBSERVATION_FEATURES = 10  # per UAV, before its neighbours (docs/model.md)
NEIGHBOUR_OBSERVATION_FEATURES = 8  # per neighbour slot


@struct.dataclass
class EnvParams:
    """Constants of the UAV swarm defense model (defaults: MODEL.md).

    Lengths are in field units (the battlefield is ``[0, field_size]^2``),
    times in seconds, speeds in units/s, accelerations in units/s^2.

    Static fields (shape or code-path defining):
        num_uavs: swarm size N, 1..64.
        num_neighbours: neighbours each UAV hears from (3 in the paper); the
            observation has ``10 + 8 * num_neighbours`` features (34).
        observation_mode: ``"paper"`` (absolute, MODEL.md order) or
            ``"egocentric"`` (relative to the UAV, with boundary distance and
            bearing; same dimension).
        reward_mode: ``"team"`` (every surviving UAV gets the kill reward) or
            ``"shooter"`` (only the UAVs whose shot killed).

    Traced fields:
        field_size: side of the square battlefield (100).
        dt: simulation cycle in s (0.1).
        max_steps: truncation horizon in cycles (400).
        target_spawn_low / target_spawn_high: (x, y) corners of the target's
            spawn box ((20, 10) .. (30, 20)).
        target_velocity: constant target velocity (2, 0).
        uav_spawn_gap_min / uav_spawn_gap_max: horizontal gap between a UAV and
            the target at spawn, on the chosen side (4 .. 8).
        uav_spawn_half_height: vertical half-extent of the spawn boxes (4).
        uav_spawn_heading_max: spawn heading is uniform in [0, this] rad (pi/2).
        uav_speed_min / uav_speed_max: speed clamp, also the spawn speed range
            (3 .. 7).
        accel_tangential_max: bound of a_par (2); actions are clipped to +-this.
        accel_normal_max: bound of a_perp (1).
        enemy_spawn_low / enemy_spawn_high: enemy spawn box ((70, 70) .. (90, 90)).
        enemy_speed: constant enemy speed, 1.5 * uav_speed_max (10.5).
        collision_course_prob: probability an episode uses collision-course
            guidance instead of pure pursuit (0.5).
        hit_radius: the target is destroyed when the enemy passes this close (1).
        detection_noise_ratio: detection noise sigma per axis / true distance (1/60).
        attack_radius: a UAV fires when the enemy is closer than this (3).
        attack_cooldown: cycles between two shots of one UAV (3).
        kill_prob_max / kill_prob_coef / kill_distance_scale: kill probability
            ``clip(max - coef * (d / scale)^2, 0, 1)`` (0.85, 3.777, 10).
        kill_reward: reward on enemy destroyed (+100).
        target_lost_reward: reward on target destroyed (-100).
        crash_reward: reward of a UAV that left the field (-10).
        threat_coef: weight of the ``-threat_coef / d_ct`` shaping term (20).
        approach_coef: weight of the approach terms ``(d - d') + v cos(beta)``
            of the shaping reward (1, as in MODEL.md).
    """

    num_uavs: int = struct.field(pytree_node=False, default=5)
    num_neighbours: int = struct.field(pytree_node=False, default=3)
    observation_mode: str = struct.field(pytree_node=False, default="paper")
    reward_mode: str = struct.field(pytree_node=False, default="team")

    field_size: float = 100.0
    dt: float = 0.1
    max_steps: int = 400

    target_spawn_low: tuple[float, float] = (20.0, 10.0)
    target_spawn_high: tuple[float, float] = (30.0, 20.0)
    target_velocity: tuple[float, float] = (2.0, 0.0)

    uav_spawn_gap_min: float = 4.0
    uav_spawn_gap_max: float = 8.0
    uav_spawn_half_height: float = 4.0
    uav_spawn_heading_max: float = math.pi / 2
    uav_speed_min: float = 3.0
    uav_speed_max: float = 7.0
    accel_tangential_max: float = 2.0
    accel_normal_max: float = 1.0

    enemy_spawn_low: tuple[float, float] = (70.0, 70.0)
    enemy_spawn_high: tuple[float, float] = (90.0, 90.0)
    enemy_speed: float = 10.5
    collision_course_prob: float = 0.5
    hit_radius: float = 1.0

    detection_noise_ratio: float = 1.0 / 60.0

    attack_radius: float = 3.0
    attack_cooldown: int = 3
    kill_prob_max: float = 0.85
    kill_prob_coef: float = 3.777
    kill_distance_scale: float = 10.0

    kill_reward: float = 100.0
    target_lost_reward: float = -100.0
    crash_reward: float = -10.0
    threat_coef: float = 20.0
    approach_coef: float = 1.0

    @property
    def observation_dim(self) -> int:
        """Features per UAV observation: 10 own + 8 per neighbour (34)."""
        return OWN_OBSERVATION_FEATURES + NEIGHBOUR_OBSERVATION_FEATURES * self.num_neighbours


def zero_kill_distance(params: EnvParams) -> np.ndarray:
    """Distance at which the kill probability reaches 0 (4.74 by default; batched params too)."""
    scale, p_max, coef = (np.asarray(getattr(params, name), np.float64) for name in
                          ("kill_distance_scale", "kill_prob_max", "kill_prob_coef"))
    return scale * np.sqrt(p_max / coef)


# Each field's declared type: "int", "float", "str" or "pair" (of floats).
FIELD_KINDS = MappingProxyType({f.name: "pair" if str(f.type).startswith("tuple") else str(f.type)
                                for f in dataclasses.fields(EnvParams)})


def _fail(field: str, value: Any, allowed: str) -> None:
    raise ValueError(f"EnvParams.{field}={short_repr(value)} is invalid: allowed {allowed}")


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, (bool, np.bool_))


def _is_array(value: Any) -> bool:
    """A NumPy or JAX array or scalar: kept as it is, `validate_params` checks it."""
    return hasattr(value, "dtype") and hasattr(value, "shape")


def _float(name: str, value: Any) -> float:
    number = parse_number(value)
    if number is None:
        _fail(name, value, "a number (not a boolean)" if isinstance(value, bool) else "a number")
    problem = float32_problem(number)
    if problem:
        _fail(name, value, problem.removeprefix("expected "))
    return float(number)


def convert_field(name: str, kind: str, value: Any) -> Any:
    """`value` of field `name` as its declared `kind` (`FIELD_KINDS`); ValueError if not one.

    float: an int or a float (not a boolean), or a number that YAML 1.1 reads as a
    string ("5e-2" is 0.05, as in a config's float fields); int: an integer, not a
    boolean; str: a string; pair: two such floats (x, y). NumPy and JAX arrays
    (batches of values for `vmap`) are kept for `validate_params` to check.
    """
    if _is_array(value) and kind in ("float", "int", "pair"):
        return value
    if kind == "float":
        return _float(name, value)
    if kind == "int":
        if not _is_int(value):
            _fail(name, value, "an integer (not a boolean)" if isinstance(value, bool)
                  else "an integer")
        return int(value)
    if kind == "str":
        if not isinstance(value, str):
            _fail(name, value, "a string")
        return value
    numbers = ([parse_number(v) for v in value]
               if isinstance(value, Sequence) and not isinstance(value, str) else [])
    if len(numbers) != 2 or None in numbers:
        _fail(name, value, "a pair of numbers (x, y)")
    for problem in filter(None, map(float32_problem, numbers)):
        _fail(name, value, f"a pair of numbers (x, y), each {problem.removeprefix('expected ')}")
    return tuple(float(number) for number in numbers)


def convert_overrides(overrides: Mapping[Any, Any]) -> dict[str, Any]:
    """`EnvParams` overrides by field name, each as its field's type (`convert_field`).

    Raises:
        ValueError: a name that is not a field (num_uavs is given on its own) or a
            value of the wrong type, naming it.
    """
    known = sorted(set(FIELD_KINDS) - {"num_uavs"})
    unknown = sorted((name for name in overrides if name not in known), key=repr)
    if unknown:
        raise ValueError(f"unknown EnvParams field(s) {short_repr(unknown, 200)} (num_uavs is "
                         f"given on its own: make's first argument, a config's env.num_uavs); "
                         f"known fields: {known}")
    return {name: convert_field(name, FIELD_KINDS[name], value)
            for name, value in overrides.items()}


def _numbers(params: EnvParams, name: str) -> np.ndarray:
    """A traced field as a float64 array (any batch shape); fails unless finite float32
    numbers (booleans and strings are not numbers)."""
    value = getattr(params, name)
    try:
        array = np.asarray(value)
    except (TypeError, ValueError, OverflowError):
        _fail(name, value, "numbers")
    if array.dtype.kind not in "iuf":
        _fail(name, value, "numbers (not booleans or strings)")
    try:
        array = array.astype(np.float64)
    except OverflowError:
        _fail(name, value, "finite float32 numbers, |x| <= 3.4e38")
    if not np.all(np.isfinite(array)):
        _fail(name, value, "finite numbers")
    if np.any(np.abs(array) > FLOAT32_MAX):
        _fail(name, value, "finite float32 numbers, |x| <= 3.4e38")
    if FIELD_KINDS[name] == "pair" and array.shape[-1:] != (2,):
        _fail(name, value, "a pair of numbers (x, y)")
    return array


def _require(ok: Any, params: EnvParams, name: str, allowed: str) -> None:
    if not np.all(ok):
        _fail(name, getattr(params, name), allowed)


def _traced_field_names() -> list[str]:
    return [f.name for f in dataclasses.fields(EnvParams) if f.metadata.get("pytree_node", True)]


def validate_params(params: EnvParams) -> EnvParams:
    """Check concrete params; raise ValueError naming the first bad field.

    Traced fields may hold arrays with a batch shape (params stacked for `vmap`);
    every element is checked. Must be called on concrete (not traced) values,
    as `make` does. Returns the params unchanged so it can be chained.
    """
    if not _is_int(params.num_uavs) or not 1 <= params.num_uavs <= MAX_UAVS:
        _fail("num_uavs", params.num_uavs, f"an integer in [1, {MAX_UAVS}]")
    if not _is_int(params.num_neighbours) or not 0 <= params.num_neighbours < MAX_UAVS:
        _fail("num_neighbours", params.num_neighbours, f"an integer in [0, {MAX_UAVS - 1}]")
    for name, modes in (("observation_mode", OBSERVATION_MODES), ("reward_mode", REWARD_MODES)):
        if not isinstance(getattr(params, name), str) or getattr(params, name) not in modes:
            _fail(name, getattr(params, name), f"one of {modes}")
    v = {name: _numbers(params, name) for name in _traced_field_names()}
    for name in ("max_steps", "attack_cooldown"):
        value = np.asarray(getattr(params, name))
        allowed = f"an integer in [1, {MAX_CYCLES}]"
        if value.dtype == bool or not np.issubdtype(value.dtype, np.integer):
            _fail(name, getattr(params, name), allowed)
        _require((value >= 1) & (value <= MAX_CYCLES), params, name, allowed)
    for name in ("field_size", "dt", "enemy_speed", "hit_radius", "attack_radius",
                 "kill_distance_scale", "kill_prob_coef", "uav_speed_min"):
        _require(v[name] > 0, params, name, "a finite number > 0")
    for name in ("accel_tangential_max", "accel_normal_max", "uav_spawn_half_height",
                 "uav_spawn_gap_min", "detection_noise_ratio", "threat_coef",
                 "approach_coef"):
        _require(v[name] >= 0, params, name, "a finite number >= 0")
    _require(v["uav_speed_min"] <= v["uav_speed_max"], params, "uav_speed_min",
             f"<= uav_speed_max={params.uav_speed_max}")
    _require(v["uav_spawn_gap_min"] <= v["uav_spawn_gap_max"], params, "uav_spawn_gap_min",
             f"<= uav_spawn_gap_max={params.uav_spawn_gap_max}")
    _require((v["uav_spawn_heading_max"] >= 0) & (v["uav_spawn_heading_max"] <= 2 * math.pi),
             params, "uav_spawn_heading_max", "[0, 2*pi]")
    _require((v["collision_course_prob"] >= 0) & (v["collision_course_prob"] <= 1), params,
             "collision_course_prob", "[0, 1]")
    _require((v["kill_prob_max"] > 0) & (v["kill_prob_max"] <= 1), params, "kill_prob_max",
             "(0, 1]")
    zero_kill = zero_kill_distance(params)
    _require(v["attack_radius"] <= zero_kill, params, "attack_radius",
             f"(0, {np.min(zero_kill):.4f}]: beyond that the kill probability is 0")
    for box in ("target_spawn", "enemy_spawn"):
        low, high = v[f"{box}_low"], v[f"{box}_high"]
        _require((low >= 0) & (low <= high) & (high <= v["field_size"]), params, f"{box}_low",
                 f"0 <= {box}_low <= {box}_high <= field_size on each axis "
                 f"(high: {short_repr(getattr(params, f'{box}_high'))})")
    _check_uav_spawn_inside(params, v)
    target_speed = np.hypot(v["target_velocity"][0], v["target_velocity"][1])
    _require(target_speed < v["enemy_speed"], params, "target_velocity",
             f"a speed below enemy_speed={params.enemy_speed} (collision course needs it)")
    return params


def _check_uav_spawn_inside(params: EnvParams, v: dict[str, np.ndarray]) -> None:
    """UAV spawn boxes (beside every possible target spawn) lie inside the field."""
    x_low = v["target_spawn_low"][0] - v["uav_spawn_gap_max"]
    x_high = v["target_spawn_high"][0] + v["uav_spawn_gap_max"]
    y_low = v["target_spawn_low"][1] - v["uav_spawn_half_height"]
    y_high = v["target_spawn_high"][1] + v["uav_spawn_half_height"]
    inside = (x_low >= 0) & (y_low >= 0) & (x_high <= v["field_size"]) & (y_high <= v["field_size"])
    _require(inside, params, "uav_spawn_gap_max",
             "values (with uav_spawn_half_height) keeping the UAV spawn boxes inside the field "
             f"(they span x [{np.min(x_low)}, {np.max(x_high)}], "
             f"y [{np.min(y_low)}, {np.max(y_high)}])")
