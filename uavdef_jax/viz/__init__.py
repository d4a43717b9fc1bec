"""Figures: episode trajectories."""

from uavdef_jax.viz.trajectory import plot_trajectory

__all__ = ["plot_trajectory"]
