"""Property tests over degenerate geometry: every output stays finite and sane."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

import uavdef_jax
from uavdef_jax.env.draws import sample_step_draws

SWARM_SIZES = (1, 2, 5, 64)


@functools.cache
def _compiled(num_uavs: int):
    env, params = uavdef_jax.make(num_uavs=num_uavs)

    @jax.jit
    def step(state, action, key):
        return env.step_with_draws(state, action, sample_step_draws(key, params), params)

    return env, params, step, jax.jit(env.reset), jax.jit(env.observe)


@st.composite
def scenes(draw):
    num_uavs = draw(st.sampled_from(SWARM_SIZES))
    coord = st.floats(0.0, 100.0, allow_nan=False, width=32)
    speed = st.floats(3.0, 7.0, width=32)
    angle = st.floats(-3.0, 3.0, width=32)
    anchor = np.array([draw(coord), draw(coord)], np.float32)
    coincident = draw(st.booleans())
    if coincident:  # every UAV on one point
        pos = np.tile(anchor, (num_uavs, 1))
    else:
        pos = np.array([[draw(coord), draw(coord)] for _ in range(num_uavs)], np.float32)
    headings = np.array([draw(angle) for _ in range(num_uavs)], np.float32)
    speeds = np.array([draw(speed) for _ in range(num_uavs)], np.float32)
    vel = speeds[:, None] * np.stack([np.cos(headings), np.sin(headings)], -1)
    placement = draw(st.sampled_from(["on_uav", "on_target", "apart"]))
    target = np.array([draw(coord), draw(coord)], np.float32)
    enemy = {"on_uav": pos[0], "on_target": target}.get(
        placement, np.array([draw(coord), draw(coord)], np.float32))
    action = np.array([[draw(st.floats(-5, 5, width=32)), draw(st.floats(-5, 5, width=32))]
                       for _ in range(num_uavs)], np.float32)
    return num_uavs, pos, vel, enemy, target, action, draw(st.integers(0, 2**31 - 1))


@given(scenes())
def test_step_outputs_are_finite_for_degenerate_geometry(scene):
    num_uavs, pos, vel, enemy, target, action, seed = scene
    _, params, step, reset, observe = _compiled(num_uavs)
    _, state = reset(jax.random.key(seed), params)
    state = state.replace(
        uav_pos=jnp.asarray(pos), uav_vel=jnp.asarray(vel), enemy_pos=jnp.asarray(enemy),
        target_pos=jnp.asarray(target), detected_enemy_pos=jnp.tile(jnp.asarray(enemy),
                                                                    (num_uavs, 1)))
    obs_before = observe(state, params)
    assert np.all(np.isfinite(np.asarray(obs_before)))
    obs, next_state, reward, terminated, truncated, info = step(
        state, jnp.asarray(action), jax.random.key(seed))
    for leaf in jax.tree.leaves((obs, next_state, reward, info)):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            assert np.all(np.isfinite(np.asarray(leaf)))
    speeds = np.linalg.norm(np.asarray(next_state.uav_vel), axis=-1)
    assert np.all((speeds >= 3.0 - 1e-4) & (speeds <= 7.0 + 1e-4))
    if np.allclose(enemy, target):
        # An enemy sitting on the target hits it unless it is shot first.
        assert int(info["outcome"]) in (1, 2)
