"""The body-frame input features against a hand-computed scene."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.agents import Actor, Critic, body_frame_features
from uavdef_jax.agents.features import network_input

# One UAV at (0.5, 0.5) flying north (forward (0, 1), left (-1, 0)), in observation units;
# one neighbour east of it, the other two neighbour slots empty.
OWN = [0.4, 0.5, 0.5, 0.5, 0.0, 0.5, 0.5, 0.8, 0.6, -0.8]
NEIGHBOUR = [0.6, 0.5, 0.5, 0.0, 0.5, 0.9, 0.0, -1.0]
OBS = jnp.array(OWN + NEIGHBOUR + [0.0] * 16, jnp.float32)


def test_body_frame_features_of_a_hand_computed_scene():
    features = np.asarray(body_frame_features(OBS))
    assert features.shape == (73,)
    np.testing.assert_array_equal(features[:34], OBS)
    own = [
        0.0, 0.1,  # target 0.1 west: to the left of a UAV flying north
        0.3, 0.0,  # enemy 0.3 ahead
        -0.8, -0.6,  # enemy velocity (0.6, -0.8): coming towards it, drifting right
        0.3, -0.1,  # enemy - target (0.1, 0.3)
        0.5, 0.3, 0.1, np.sqrt(0.1),  # own speed; |enemy - own|, |target - own|, |enemy - target|
    ]
    neighbour = [
        0.0, -0.1,  # 0.1 east: to the right
        0.0, -0.5,  # flying east: to the right
        0.4, 0.0,  # its detected enemy 0.4 ahead of this UAV
        -1.0, 0.0,  # its detected enemy velocity (0, -1): straight towards this UAV
        0.1,
    ]
    np.testing.assert_allclose(features[34:], own + neighbour + [0.0] * 18, atol=1e-6)


def test_body_frame_features_keep_batch_axes_and_do_not_depend_on_the_world_frame():
    """Rotating and translating the whole scene changes the raw part only."""
    angle = 0.7
    rotation = jnp.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    pairs = OBS.reshape(-1, 2)
    is_position = np.array([1, 1, 0, 1, 0] + [1, 0, 1, 0] * 3, bool)
    moved = pairs @ rotation.T + jnp.where(is_position[:, None], jnp.array([0.2, -0.1]), 0.0)
    moved = jnp.where(jnp.any(pairs != 0, axis=-1, keepdims=True), moved, 0.0).reshape(-1)
    batch = jnp.stack([OBS, moved]).reshape(1, 2, 34)
    features = body_frame_features(batch)
    assert features.shape == (1, 2, 73)
    np.testing.assert_allclose(features[0, 0, 34:], features[0, 1, 34:], atol=1e-5)


def test_body_frame_width_follows_the_neighbour_slots():
    assert body_frame_features(jnp.zeros(34)).shape == (73,)
    assert body_frame_features(jnp.zeros(10)).shape == (22,)
    with pytest.raises(ValueError, match="10 \\+ 8k"):
        body_frame_features(jnp.zeros(33))
    with pytest.raises(ValueError, match="observation features"):
        network_input(OBS, "polar")


def test_networks_read_the_body_frame_features():
    obs = jnp.tile(OBS, (4, 5, 1))
    actor = Actor(hidden=(8,), action_scale=(2.0, 1.0), features="body_frame")
    critic = Critic(hidden=(8,), features="body_frame")
    actor_params = actor.init(jax.random.key(0), obs)
    critic_params = critic.init(jax.random.key(1), obs, jnp.zeros((4, 5, 2)))
    assert actor_params["params"]["Dense_0"]["kernel"].shape == (73, 8)
    assert critic_params["params"]["Dense_0"]["kernel"].shape == (75, 8)
    assert actor.apply(actor_params, obs).shape == (4, 5, 2)
    assert critic.apply(critic_params, obs, jnp.zeros((4, 5, 2))).shape == (4, 5)
