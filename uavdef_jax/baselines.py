"""Hand-made policies that read only the observation: the bars a learned policy must clear.

Every policy has the signature `policy(key, obs, params) -> action` for ONE
episode: obs [N, 34] in the "paper" observation mode, action [N, 2] in physical
units. They are pure and jittable; `vmap` them like the env.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp

from uavdef_jax.env.dynamics import COLLISION_COURSE, enemy_velocity
from uavdef_jax.env.geometry import dot, norm, rotate_90, unit
from uavdef_jax.env.params import EnvParams

Policy = Callable[[jax.Array, jax.Array, EnvParams], jax.Array]

STEERING_GAIN = 4.0  # a_perp per radian of heading error, in units of accel_normal_max
BRAKE_TIME = 4.0  # s: an intercepting UAV brakes when the meeting is this close


class OwnView(NamedTuple):
    """What one UAV's observation says about itself and the scene, in physical units."""

    target: jax.Array  # [N, 2]
    pos: jax.Array  # [N, 2]
    vel: jax.Array  # [N, 2]
    enemy: jax.Array  # [N, 2] detected enemy position
    enemy_vel: jax.Array  # [N, 2] detected enemy velocity


def require_paper_observation(params: EnvParams) -> None:
    """Raise ValueError unless params use the "paper" observation the baselines read."""
    if params.observation_mode != "paper":
        raise ValueError(
            f"baseline policies read the 'paper' observation, got {params.observation_mode!r}"
        )


def decode_observation(obs: jax.Array, params: EnvParams) -> OwnView:
    """Undo the normalisation of the first 10 ("paper" mode) features."""
    require_paper_observation(params)
    length, speed = params.field_size, params.enemy_speed
    return OwnView(
        target=obs[:, 0:2] * length,
        pos=obs[:, 2:4] * length,
        vel=obs[:, 4:6] * speed,
        enemy=obs[:, 6:8] * length,
        enemy_vel=obs[:, 8:10] * speed,
    )


def steer(vel: jax.Array, aim: jax.Array, throttle: jax.Array, params: EnvParams) -> jax.Array:
    """Action [N, 2] turning each velocity towards a direction `aim` [N, 2].

    `throttle` [N] or [] is the tangential acceleration, clipped to its bound.
    """
    forward = unit(vel)
    error = jnp.arctan2(dot(rotate_90(forward), aim), dot(forward, aim))
    a_perp = jnp.clip(STEERING_GAIN * error, -1.0, 1.0) * params.accel_normal_max
    a_par = jnp.clip(throttle, -params.accel_tangential_max, params.accel_tangential_max)
    return jnp.stack([jnp.broadcast_to(a_par, a_perp.shape), a_perp], axis=-1)


def random_policy(key: jax.Array, obs: jax.Array, params: EnvParams) -> jax.Array:
    """Uniform random accelerations within the bounds."""
    bound = jnp.array([params.accel_tangential_max, params.accel_normal_max])
    return jax.random.uniform(key, (obs.shape[0], 2), minval=-bound, maxval=bound)


def pursuit_policy(key: jax.Array, obs: jax.Array, params: EnvParams) -> jax.Array:
    """Full throttle, steering straight at the detected enemy."""
    del key
    view = decode_observation(obs, params)
    return steer(view.vel, view.enemy - view.pos, params.accel_tangential_max, params)


def intercept_policy(key: jax.Array, obs: jax.Array, params: EnvParams) -> jax.Array:
    """Lead the enemy's predicted position and brake before the meeting.

    Each UAV predicts the enemy's velocity from its own detection with the
    collision-course law (which needs only the model's constant target velocity
    and enemy speed; for a pure-pursuit enemy it is a close approximation), aims
    at the point the enemy will reach after the time-to-go of a head-on meeting,
    and brakes to its minimum speed within BRAKE_TIME of it, which lengthens the
    time the enemy spends inside the attack radius (`intercept_actions`).
    """
    del key
    view = decode_observation(obs, params)
    predict = jax.vmap(enemy_velocity, in_axes=(0, 0, None, None))
    enemy_vel = predict(view.enemy, view.target, COLLISION_COURSE, params)  # [N, 2]
    return intercept_actions(view._replace(enemy_vel=enemy_vel), params)


def intercept_actions(view: OwnView, params: EnvParams) -> jax.Array:
    """The intercept heuristic's action [N, 2] given what each UAV takes to be the scene.

    `view.enemy_vel` is the enemy velocity each UAV predicts (units/s); the other
    fields are positions (field units) and velocities (units/s), as `OwnView`.
    """
    distance = norm(view.enemy - view.pos)
    time_to_go = distance / (params.enemy_speed + norm(view.vel))
    lead = jnp.minimum(time_to_go, norm(view.target - view.enemy) / params.enemy_speed)
    aim_point = view.enemy + lead[:, None] * view.enemy_vel
    throttle = jnp.where(time_to_go < BRAKE_TIME, -params.accel_tangential_max,
                         params.accel_tangential_max)
    return steer(view.vel, aim_point - view.pos, throttle, params)


POLICIES: dict[str, Policy] = {
    "random": random_policy,
    "pursuit": pursuit_policy,
    "intercept": intercept_policy,
}


def get_policy(name: str) -> Policy:
    """Look up a baseline by name; raises ValueError listing the known ones."""
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; choose from {sorted(POLICIES)}")
    return POLICIES[name]
