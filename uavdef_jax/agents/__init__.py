"""DDPG agents: parameter-shared actor and critic, losses and updates."""

from uavdef_jax.agents.ddpg import (
    DDPG,
    DDPGState,
    Transition,
    UpdateMetrics,
    add_exploration_noise,
    make_ddpg,
    make_optimizer,
    noise_sigma,
    soft_update,
    td_target,
    weighted_squared_td,
)
from uavdef_jax.agents.networks import Actor, Critic

__all__ = [
    "DDPG", "Actor", "Critic", "DDPGState", "Transition", "UpdateMetrics",
    "add_exploration_noise", "make_ddpg", "make_optimizer", "noise_sigma", "soft_update",
    "td_target", "weighted_squared_td",
]
