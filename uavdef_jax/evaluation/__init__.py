"""Batched policy evaluation: success rates with intervals, episode recordings."""

from uavdef_jax.evaluation.rollouts import (
    EpisodeOutcomes,
    Trajectory,
    play_first_episodes,
    record_episode,
    run_episodes,
)
from uavdef_jax.evaluation.stats import summarize_outcomes, wilson_interval

__all__ = [
    "EpisodeOutcomes",
    "Trajectory",
    "play_first_episodes",
    "record_episode",
    "run_episodes",
    "summarize_outcomes",
    "wilson_interval",
]
