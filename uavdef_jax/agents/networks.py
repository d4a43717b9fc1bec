"""The paper's actor and critic (MODEL.md), shared by every UAV.

Both act on the last axis, so any leading batch shape works:
`[num_envs, num_uavs, 34]` observations give `[num_envs, num_uavs, 2]` actions.
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

from uavdef_jax.agents.features import network_input

# Uniform init of the output layers, as in DDPG: actions start near zero, Q near zero.
FINAL_LAYER_INIT_SCALE = 3e-3


def _symmetric_uniform(scale: float):
    """Initializer drawing uniformly from [-scale, scale]."""

    def init(key, shape, dtype=jnp.float32):
        return nn.initializers.uniform(2 * scale)(key, shape, dtype) - scale

    return init


@jax.custom_vjp
def bounded_action(preactivation):
    """clip(u, -1, 1), with the inverted gradients of Hausknecht & Stone (2016).

    The gradient g of a loss with respect to the action is passed to u scaled
    by the room left in the direction a descent step moves u: (1 - u) / 2 when
    it raises u (g < 0), (u + 1) / 2 when it lowers u. A bound is approached
    ever more slowly, is never passed for long (beyond it the scale turns
    negative) and, unlike a saturated tanh, never stops the gradient that
    leads back inside.
    """
    return jnp.clip(preactivation, -1.0, 1.0)


def _bounded_action_forward(preactivation):
    return jnp.clip(preactivation, -1.0, 1.0), preactivation


def _bounded_action_backward(preactivation, gradient):
    room = jnp.where(gradient < 0, 1.0 - preactivation, preactivation + 1.0) / 2.0
    return (gradient * room,)


bounded_action.defvjp(_bounded_action_forward, _bounded_action_backward)


class Actor(nn.Module):
    """Observation [..., obs_dim] -> action [..., 2] in physical units.

    ReLU hidden layers; the output u [..., 2] becomes an action within the
    bounds (a_par in [-action_scale[0], +], a_perp in [-action_scale[1], +])
    by `output`: ``tanh`` (the paper's, tanh(u) * bounds) or ``clip``
    (clip(u, -1, 1) * bounds, differentiated by `bounded_action`'s inverted
    gradients). With `squash=False` it returns u itself. `features` is what
    the first layer reads (`agents.features.network_input`): ``raw`` or
    ``body_frame``.
    """

    hidden: Sequence[int]
    action_scale: Sequence[float]
    output: str = "tanh"
    features: str = "raw"

    @nn.compact
    def __call__(self, obs: jnp.ndarray, squash: bool = True) -> jnp.ndarray:
        x = network_input(obs, self.features)
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        x = nn.Dense(len(self.action_scale), kernel_init=_symmetric_uniform(
            FINAL_LAYER_INIT_SCALE))(x)
        return self.squash(x) if squash else x

    def squash(self, preactivation: jnp.ndarray) -> jnp.ndarray:
        """The action of output u, in physical units: tanh(u) or clip(u, -1, 1) times the bounds."""
        if self.output == "clip":
            bounded = bounded_action(preactivation)
        else:
            bounded = jnp.tanh(preactivation)
        return bounded * jnp.asarray(self.action_scale, jnp.float32)


class Critic(nn.Module):
    """(observation [..., obs_dim], normalised action [..., 2]) -> Q [...].

    The action enters the first layer with the observation (36 inputs), scaled
    to [-1, 1] by the action bounds, and so do the neighbours' normalised
    actions [..., k, 2] when given (2k more inputs, zeros for empty slots).
    `output` is ``tanh`` (the paper's, Q in [-1, 1]) or ``linear``. With
    `layer_norm` every hidden layer is Dense -> LayerNorm -> ReLU. With
    `num_bins` > 0 the critic returns the logits [..., num_bins] of a
    histogram over Q instead (`output` unused). `features` is what it reads
    of the observation, as for the `Actor`.
    """

    hidden: Sequence[int]
    output: str = "tanh"
    layer_norm: bool = False
    num_bins: int = 0
    features: str = "raw"

    @nn.compact
    def __call__(self, obs: jnp.ndarray, action: jnp.ndarray,
                 neighbour_action: jnp.ndarray | None = None) -> jnp.ndarray:
        inputs = [network_input(obs, self.features), action]
        if neighbour_action is not None:
            inputs.append(neighbour_action.reshape(neighbour_action.shape[:-2] + (-1,)))
        x = jnp.concatenate(inputs, axis=-1)
        for width in self.hidden:
            x = nn.Dense(width)(x)
            x = nn.relu(nn.LayerNorm()(x) if self.layer_norm else x)
        if self.num_bins:
            return nn.Dense(self.num_bins,
                            kernel_init=_symmetric_uniform(FINAL_LAYER_INIT_SCALE))(x)
        q = nn.Dense(1, kernel_init=_symmetric_uniform(FINAL_LAYER_INIT_SCALE))(x)[..., 0]
        return jnp.tanh(q) if self.output == "tanh" else q
