"""Figures: episode trajectories and animations, multi-seed learning curves, swarm-size scaling."""

from uavdef_jax.viz.animation import animate_trajectory
from uavdef_jax.viz.results import (
    plot_episode_reward,
    plot_layer_stats,
    plot_sample_efficiency,
    plot_success_rate,
    plot_swarm_size,
    seed_band,
    time_to_threshold,
)
from uavdef_jax.viz.trajectory import draw_trajectory, plot_trajectory, trajectory_image

__all__ = [
    "animate_trajectory",
    "draw_trajectory",
    "plot_episode_reward",
    "plot_layer_stats",
    "plot_sample_efficiency",
    "plot_success_rate",
    "plot_swarm_size",
    "plot_trajectory",
    "seed_band",
    "time_to_threshold",
    "trajectory_image",
]
