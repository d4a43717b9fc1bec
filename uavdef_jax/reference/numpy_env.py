"""Plain-NumPy reference implementation of the model (docs/model.md, "As built").

It is the independent oracle the JAX environment is tested against, so it imports neither
jax nor `uavdef_jax.env`. Everything is batched over B episodes (leading axis B) and computed
in float64; counters are int32. Positions are in field units, velocities in units/s,
accelerations in units/s^2.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

_EPS = 1e-6  # the model's norm guard (unit, heading, speed direction)
_SWEEP_EPS = 1e-12  # guard of the swept impact test's division
_BOUNDARY_NORMALS = np.array([[-1.0, 0.0], [0.0, -1.0], [1.0, 0.0], [0.0, 1.0]])

_INT_PARAMS = ("num_uavs", "num_neighbours", "max_steps", "attack_cooldown")
_STR_PARAMS = ("observation_mode", "reward_mode")
_VECTOR_PARAMS = ("target_spawn_low", "target_spawn_high", "target_velocity",
                  "enemy_spawn_low", "enemy_spawn_high")
_FLOAT_PARAMS = ("field_size", "dt", "uav_spawn_gap_min", "uav_spawn_gap_max",
                 "uav_spawn_half_height", "uav_spawn_heading_max", "uav_speed_min",
                 "uav_speed_max", "accel_tangential_max", "accel_normal_max", "enemy_speed",
                 "collision_course_prob", "hit_radius", "detection_noise_ratio",
                 "attack_radius", "kill_prob_max", "kill_prob_coef", "kill_distance_scale",
                 "kill_reward", "target_lost_reward", "crash_reward", "threat_coef",
                 "approach_coef")
_INT_STATE_FIELDS = ("uav_cooldown", "guidance", "step_count", "episode_index")


class ResetDrawsNP(NamedTuple):
    """Draws defining B new episodes (N = num_uavs); u uniform in [0, 1), z standard normal."""

    target_u: np.ndarray  # [B, 2] target spawn: low + u * (high - low)
    uav_side_u: np.ndarray  # [B, N] < 0.5: spawn left of the target, else right
    uav_offset_u: np.ndarray  # [B, N, 2] gap fraction (x) and height fraction (y)
    uav_speed_u: np.ndarray  # [B, N] speed_min + u * (speed_max - speed_min)
    uav_heading_u: np.ndarray  # [B, N] heading = u * uav_spawn_heading_max
    enemy_u: np.ndarray  # [B, 2] enemy spawn: low + u * (high - low)
    guidance_u: np.ndarray  # [B] < collision_course_prob: collision course
    detection_noise: np.ndarray  # [B, N, 2] first detection noise, in sigmas


class StepDrawsNP(NamedTuple):
    """Draws consumed by B steps, including those of a possible auto-reset."""

    detection_noise: np.ndarray  # [B, N, 2] detection noise, in sigmas
    kill_u: np.ndarray  # [B, N] a shot kills when kill_u < kill probability
    reset: ResetDrawsNP  # used only by the episodes that end this step


@dataclasses.dataclass
class RefState:
    """Batched state of B episodes; fields as in `uavdef_jax.env.state.EnvState`.

    Fields are coerced to float64 (floats) or int32 (counters) on construction.
    """

    uav_pos: np.ndarray  # [B, N, 2]
    uav_vel: np.ndarray  # [B, N, 2]
    uav_cooldown: np.ndarray  # [B, N] int32, cycles until the UAV may fire (0: ready)
    detected_enemy_pos: np.ndarray  # [B, N, 2] latest noisy detection of each UAV
    detected_enemy_vel: np.ndarray  # [B, N, 2] finite difference of detections / dt
    enemy_pos: np.ndarray  # [B, 2]
    target_pos: np.ndarray  # [B, 2]
    guidance: np.ndarray  # [B] int32, 0 pure pursuit, 1 collision course
    step_count: np.ndarray  # [B] int32, cycles elapsed in this episode
    episode_index: np.ndarray  # [B] int32, episodes started in this slot before this one

    def __post_init__(self) -> None:
        for field in dataclasses.fields(self):
            dtype = np.int32 if field.name in _INT_STATE_FIELDS else np.float64
            setattr(self, field.name, np.asarray(getattr(self, field.name), dtype=dtype))


def _read_params(params: Any) -> SimpleNamespace:
    """Copy the attributes of an `EnvParams`-like object into Python / float64 values."""
    values: dict[str, Any] = {}
    for name in _INT_PARAMS:
        values[name] = int(getattr(params, name))
    for name in _STR_PARAMS:
        values[name] = str(getattr(params, name))
    for name in _VECTOR_PARAMS:
        values[name] = np.asarray(getattr(params, name), dtype=np.float64).reshape(2)
    for name in _FLOAT_PARAMS:
        values[name] = float(getattr(params, name))
    if values["observation_mode"] not in ("paper", "egocentric"):
        raise ValueError(f"unknown observation_mode {values['observation_mode']!r}")
    if values["reward_mode"] not in ("team", "shooter"):
        raise ValueError(f"unknown reward_mode {values['reward_mode']!r}")
    if values["num_uavs"] < 1 or values["num_neighbours"] < 0:
        raise ValueError("num_uavs must be >= 1 and num_neighbours >= 0")
    return SimpleNamespace(**values)


# ----------------------------------------------------------------------------- draws


def sample_reset_draws(rng: np.random.Generator, batch: int, params: Any) -> ResetDrawsNP:
    """Sample reset draws for `batch` episodes: one uniform [B, 5N + 5] and one normal call."""
    n = int(params.num_uavs)
    u = rng.random((batch, 5 * n + 5))
    return ResetDrawsNP(
        target_u=u[:, 0:2],
        uav_side_u=u[:, 2:2 + n],
        uav_offset_u=u[:, 2 + n:2 + 3 * n].reshape(batch, n, 2),
        uav_speed_u=u[:, 2 + 3 * n:2 + 4 * n],
        uav_heading_u=u[:, 2 + 4 * n:2 + 5 * n],
        enemy_u=u[:, 2 + 5 * n:4 + 5 * n],
        guidance_u=u[:, 4 + 5 * n],
        detection_noise=rng.standard_normal((batch, n, 2)),
    )


def sample_step_draws(rng: np.random.Generator, batch: int, params: Any) -> StepDrawsNP:
    """Sample step draws (detection noise, kill uniforms, auto-reset draws) for `batch`."""
    n = int(params.num_uavs)
    return StepDrawsNP(
        detection_noise=rng.standard_normal((batch, n, 2)),
        kill_u=rng.random((batch, n)),
        reset=sample_reset_draws(rng, batch, params),
    )


# ----------------------------------------------------------------------------- helpers


def _f64(x: Any) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Dot product of 2-vectors over the last axis."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1]


def _norm(x: np.ndarray) -> np.ndarray:
    """Euclidean norm over the last axis."""
    return np.sqrt(_dot(x, x))


def _unit(x: np.ndarray) -> np.ndarray:
    """x / max(norm(x), 1e-6); the zero vector maps to zero."""
    return x / np.maximum(_norm(x), _EPS)[..., None]


def _heading(v: np.ndarray) -> np.ndarray:
    """unit(v) where norm(v) > 1e-6, else (1, 0)."""
    return np.where((_norm(v) > _EPS)[..., None], _unit(v), np.array([1.0, 0.0]))


def _select(mask: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-episode choice: a where mask [B], else b (any trailing shape)."""
    return np.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b)


def _subset(state: RefState, mask: np.ndarray) -> RefState:
    """The episodes of `state` where mask [B] is true."""
    return RefState(**{f.name: getattr(state, f.name)[mask] for f in dataclasses.fields(state)})


def _wrap_angle(a: np.ndarray) -> np.ndarray:
    """Wrap angles (rad) to [-pi, pi)."""
    return np.mod(a + np.pi, 2 * np.pi) - np.pi


# ----------------------------------------------------------------------------- reset


def _reset_state(draws: Any, episode_index: np.ndarray, p: SimpleNamespace) -> RefState:
    """Spawn B new episodes from reset draws; `episode_index` [B] is stored as is."""
    target = p.target_spawn_low + _f64(draws.target_u) * (p.target_spawn_high - p.target_spawn_low)
    offset = _f64(draws.uav_offset_u)
    gap = p.uav_spawn_gap_min + offset[..., 0] * (p.uav_spawn_gap_max - p.uav_spawn_gap_min)
    left = _f64(draws.uav_side_u) < 0.5
    x = np.where(left, target[:, None, 0] - gap, target[:, None, 0] + gap)
    y = target[:, None, 1] + (2.0 * offset[..., 1] - 1.0) * p.uav_spawn_half_height
    pos = np.stack([x, y], axis=-1)
    speed = p.uav_speed_min + _f64(draws.uav_speed_u) * (p.uav_speed_max - p.uav_speed_min)
    angle = _f64(draws.uav_heading_u) * p.uav_spawn_heading_max
    vel = speed[..., None] * np.stack([np.cos(angle), np.sin(angle)], axis=-1)
    enemy = p.enemy_spawn_low + _f64(draws.enemy_u) * (p.enemy_spawn_high - p.enemy_spawn_low)
    guidance = (_f64(draws.guidance_u) < p.collision_course_prob).astype(np.int32)
    distance = _norm(enemy[:, None] - pos)
    detection = _detect(enemy, distance, _f64(draws.detection_noise), p)
    batch, n = pos.shape[:2]
    return RefState(
        uav_pos=pos,
        uav_vel=vel,
        uav_cooldown=np.zeros((batch, n), np.int32),
        detected_enemy_pos=detection,
        detected_enemy_vel=np.zeros((batch, n, 2)),
        enemy_pos=enemy,
        target_pos=target,
        guidance=guidance,
        step_count=np.zeros(batch, np.int32),
        episode_index=episode_index,
    )


def _detect(enemy: np.ndarray, distance: np.ndarray, noise: np.ndarray,
            p: SimpleNamespace) -> np.ndarray:
    """Noisy detections [B, N, 2]: enemy [B, 2] + ratio * true distance [B, N] * z [B, N, 2]."""
    return enemy[:, None] + p.detection_noise_ratio * distance[..., None] * noise


# ----------------------------------------------------------------------------- step parts


def _sanitise_actions(action: np.ndarray,
                      p: SimpleNamespace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Zero non-finite actions [B, N, 2], clip; return a_par, a_perp [B, N], invalid count [B]."""
    valid = np.all(np.isfinite(action), axis=-1)
    action = np.where(valid[..., None], action, 0.0)
    a_par = np.clip(action[..., 0], -p.accel_tangential_max, p.accel_tangential_max)
    a_perp = np.clip(action[..., 1], -p.accel_normal_max, p.accel_normal_max)
    return a_par, a_perp, np.sum(~valid, axis=-1).astype(np.int32)


def _move_uavs(pos: np.ndarray, vel: np.ndarray, a_par: np.ndarray, a_perp: np.ndarray,
               p: SimpleNamespace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kinematics with the speed clamp; return new pos, vel [B, N, 2] and crashed [B, N]."""
    head = _heading(vel)
    c, s = head[..., 0], head[..., 1]
    accel = np.stack([a_par * c - a_perp * s, a_par * s + a_perp * c], axis=-1)
    w = vel + p.dt * accel
    w_norm = _norm(w)
    direction = np.where((w_norm > _EPS)[..., None], w / np.maximum(w_norm, _EPS)[..., None],
                         head)
    vel1 = np.clip(w_norm, p.uav_speed_min, p.uav_speed_max)[..., None] * direction
    pos1 = pos + p.dt * vel1
    crashed = np.any((pos1 < 0.0) | (pos1 > p.field_size), axis=-1)
    return pos1, vel1, crashed


def _enemy_velocity(enemy: np.ndarray, target: np.ndarray, guidance: np.ndarray,
                    p: SimpleNamespace) -> np.ndarray:
    """Enemy velocity [B, 2]: pure pursuit (0) or collision course (1) on the pre-step LOS."""
    u = _unit(target - enemy)
    n = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    sr = np.clip(_dot(n, p.target_velocity) / p.enemy_speed, -1.0, 1.0)
    collision = p.enemy_speed * (np.sqrt(1.0 - sr * sr)[:, None] * u + sr[:, None] * n)
    return np.where((guidance == 1)[:, None], collision, p.enemy_speed * u)


def _attack(d1: np.ndarray, crashed: np.ndarray, cooldown: np.ndarray, kill_u: np.ndarray,
            p: SimpleNamespace) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Shots at post-step distances d1 [B, N]; return fired, kills [B, N] and new cooldown."""
    fired = ~crashed & (d1 < p.attack_radius) & (cooldown == 0)
    prob = np.clip(p.kill_prob_max - p.kill_prob_coef * (d1 / p.kill_distance_scale) ** 2,
                   0.0, 1.0)
    kills = fired & (kill_u < prob)
    cooldown1 = np.where(fired, p.attack_cooldown - 1, np.maximum(cooldown - 1, 0))
    return fired, kills, cooldown1.astype(np.int32)


def _swept_hit(enemy0: np.ndarray, target0: np.ndarray, enemy1: np.ndarray,
               target1: np.ndarray, p: SimpleNamespace) -> np.ndarray:
    """Whether the enemy passes within hit_radius of the target during the step, [B]."""
    r0 = enemy0 - target0
    dr = (enemy1 - target1) - r0
    t = np.clip(-_dot(r0, dr) / np.maximum(_dot(dr, dr), _SWEEP_EPS), 0.0, 1.0)
    return _norm(r0 + t[:, None] * dr) <= p.hit_radius


def _outcome(destroyed: np.ndarray, hit: np.ndarray, crashed_any: np.ndarray,
             step_count1: np.ndarray, p: SimpleNamespace) -> np.ndarray:
    """Outcome codes [B] int32 by precedence: 1 kill > 2 hit > 3 crash > 4 timeout > 0."""
    return np.select([destroyed, hit, crashed_any, step_count1 >= p.max_steps],
                     [1, 2, 3, 4], 0).astype(np.int32)


def _rewards(outcome: np.ndarray, crashed: np.ndarray, kills: np.ndarray, shaping: np.ndarray,
             p: SimpleNamespace) -> np.ndarray:
    """Per-UAV rewards [B, N] from the outcome [B], crashes, kills and shaping [B, N]."""
    if p.reward_mode == "shooter":
        on_kill = np.where(kills, p.kill_reward, 0.0)
    else:
        on_kill = np.full(kills.shape, p.kill_reward)
    code = outcome[:, None]
    reward = np.where(code == 1, on_kill, np.where(code == 2, p.target_lost_reward, shaping))
    return np.where(crashed, p.crash_reward, reward)


# ----------------------------------------------------------------------------- observation


def _neighbour_index(pos: np.ndarray, k: int) -> np.ndarray:
    """Indices [B, N, min(k, N-1)] of each UAV's nearest other UAVs, nearest first.

    Ties go to the lower index (stable argsort); a UAV is never its own neighbour.
    """
    n = pos.shape[1]
    dist = _norm(pos[:, :, None, :] - pos[:, None, :, :])
    dist = np.where(np.eye(n, dtype=bool), np.inf, dist)
    return np.argsort(dist, axis=-1, kind="stable")[..., :min(k, n - 1)]


def _gather(x: np.ndarray, index: np.ndarray) -> np.ndarray:
    """Per-episode gather: x [B, N, ...] at index [B, N, K] -> [B, N, K, ...]."""
    return x[np.arange(x.shape[0])[:, None, None], index]


def _boundary(pos: np.ndarray, vel: np.ndarray, field: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest-boundary distance [B, N] and bearing of its outward normal.

    The bearing (rad, in [-pi, pi)) is relative to the UAV's velocity direction; ties go to
    the first of x, y, F - x, F - y.
    """
    gaps = np.stack([pos[..., 0], pos[..., 1], field - pos[..., 0], field - pos[..., 1]], -1)
    side = np.argmin(gaps, axis=-1)
    distance = np.take_along_axis(gaps, side[..., None], axis=-1)[..., 0]
    normal = _BOUNDARY_NORMALS[side]
    bearing = np.arctan2(normal[..., 1], normal[..., 0]) - np.arctan2(vel[..., 1], vel[..., 0])
    return distance, _wrap_angle(bearing)


def _observe(state: RefState, p: SimpleNamespace) -> np.ndarray:
    """Observations [B, N, 10 + 8k] of a state in `p.observation_mode`."""
    f, s = p.field_size, p.enemy_speed
    pos, vel = state.uav_pos, state.uav_vel
    det, detvel = state.detected_enemy_pos, state.detected_enemy_vel
    index = _neighbour_index(pos, p.num_neighbours)
    n_pos, n_vel, n_det, n_detvel = (_gather(x, index) for x in (pos, vel, det, detvel))
    if p.observation_mode == "paper":
        target = np.broadcast_to(state.target_pos[:, None], pos.shape)
        own = [target / f, pos / f, vel / s, det / f, detvel / s]
        neighbours = [n_pos / f, n_vel / s, n_det / f, n_detvel / s]
    else:
        distance, bearing = _boundary(pos, vel, f)
        own = [(state.target_pos[:, None] - pos) / f, vel / s, (det - pos) / f, detvel / s,
               distance[..., None] / f, bearing[..., None] / np.pi]
        rel = pos[:, :, None]
        neighbours = [(n_pos - rel) / f, (n_vel - vel[:, :, None]) / s, (n_det - rel) / f,
                      n_detvel / s]
    batch, n = pos.shape[:2]
    slots = np.zeros((batch, n, p.num_neighbours, 8))
    slots[:, :, :index.shape[-1]] = np.concatenate(neighbours, axis=-1)
    return np.concatenate(own + [slots.reshape(batch, n, 8 * p.num_neighbours)], axis=-1)


# ----------------------------------------------------------------------------- environment


class NumpyReferenceEnv:
    """Batched NumPy implementation of the environment (reset, step with auto-reset, observe)."""

    def __init__(self, params: Any) -> None:
        """`params`: any object with the attributes of `uavdef_jax.env.params.EnvParams`."""
        self.params = _read_params(params)

    @property
    def observation_dim(self) -> int:
        """Features per UAV observation, 10 + 8 * num_neighbours."""
        return 10 + 8 * self.params.num_neighbours

    def observe(self, state: RefState) -> np.ndarray:
        """Observations [B, N, 10 + 8k] (float64) of a state."""
        return _observe(state, self.params)

    def reset(self, draws: Any) -> tuple[np.ndarray, RefState]:
        """New episodes (episode_index 0) from ResetDraws-like draws [B, ...]; (obs, state)."""
        batch = np.shape(draws.target_u)[0]
        state = _reset_state(draws, np.zeros(batch, np.int32), self.params)
        return self.observe(state), state

    def step(self, state: RefState, action: np.ndarray, draws: Any
             ) -> tuple[np.ndarray, RefState, np.ndarray, np.ndarray, np.ndarray, dict]:
        """Advance B episodes one cycle, auto-resetting those that end.

        action [B, N, 2] (a_par, a_perp) in units/s^2; draws has the attributes of
        StepDraws [B, ...]. Returns (obs [B, N, D], state, reward [B, N], terminated [B],
        truncated [B], info) with info as in docs/model.md ("Info of env.step").
        """
        p = self.params
        a_par, a_perp, invalid = _sanitise_actions(_f64(action), p)
        pos0, vel0, enemy0, target0 = (state.uav_pos, state.uav_vel, state.enemy_pos,
                                       state.target_pos)
        pos1, vel1, crashed = _move_uavs(pos0, vel0, a_par, a_perp, p)
        enemy1 = enemy0 + p.dt * _enemy_velocity(enemy0, target0, state.guidance, p)
        target1 = target0 + p.dt * p.target_velocity
        d1 = _norm(enemy1[:, None] - pos1)
        fired, kills, cooldown1 = _attack(d1, crashed, state.uav_cooldown,
                                          _f64(draws.kill_u), p)
        destroyed = np.any(kills, axis=-1)
        hit = ~destroyed & _swept_hit(enemy0, target0, enemy1, target1, p)
        det1 = _detect(enemy1, d1, _f64(draws.detection_noise), p)
        step_count1 = state.step_count + 1
        outcome = _outcome(destroyed, hit, np.any(crashed, axis=-1), step_count1, p)

        to_enemy0 = enemy0[:, None] - pos0
        threat = p.threat_coef / np.maximum(_norm(enemy1 - target1), p.hit_radius)
        approach = (_norm(to_enemy0) - d1) + _dot(vel0, _unit(to_enemy0))
        shaping = p.approach_coef * approach - threat[:, None]
        reward = _rewards(outcome, crashed, kills, shaping, p)

        post = RefState(
            uav_pos=pos1, uav_vel=vel1, uav_cooldown=cooldown1, detected_enemy_pos=det1,
            detected_enemy_vel=(det1 - state.detected_enemy_pos) / p.dt, enemy_pos=enemy1,
            target_pos=target1, guidance=state.guidance, step_count=step_count1,
            episode_index=state.episode_index,
        )
        done = outcome != 0
        fresh = _reset_state(draws.reset, state.episode_index + 1, p)
        next_state = RefState(**{
            field.name: _select(done, getattr(fresh, field.name), getattr(post, field.name))
            for field in dataclasses.fields(RefState)
        })
        final_observation = self.observe(post)
        obs = final_observation.copy()
        obs[done] = self.observe(_subset(next_state, done))
        info = {
            "outcome": outcome,
            "guidance": state.guidance.copy(),
            "episode_length": step_count1,
            "episode_index": state.episode_index.copy(),
            "invalid_actions": invalid,
            "crashed": crashed,
            "fired": fired,
            "kills": kills,
            "final_observation": final_observation,
        }
        terminated = (outcome >= 1) & (outcome <= 3)
        return obs, next_state, reward, terminated, outcome == 4, info
