"""DDPG agents: parameter-shared actor and critic, losses and updates."""

from uavdef_jax.agents.ddpg import (
    DDPG,
    DDPGState,
    UpdateMetrics,
    actor_updates,
    add_exploration_noise,
    average_decay,
    bin_centres,
    correlated_noise,
    exploration_scales,
    hl_gauss_probs,
    learning_rate_schedule,
    make_ddpg,
    make_optimizer,
    noise_multiplier,
    perturb_action,
    soft_update,
    td_target,
    weighted_squared_td,
)
from uavdef_jax.agents.features import body_frame_features
from uavdef_jax.agents.networks import Actor, Critic, bounded_action

__all__ = [
    "DDPG", "Actor", "Critic", "DDPGState", "UpdateMetrics",
    "actor_updates", "add_exploration_noise", "average_decay", "bin_centres",
    "body_frame_features", "bounded_action", "correlated_noise", "exploration_scales",
    "hl_gauss_probs", "learning_rate_schedule", "make_ddpg", "make_optimizer", "noise_multiplier",
    "perturb_action", "soft_update", "td_target", "weighted_squared_td",
]
