"""Success rates with confidence intervals and outcome breakdowns."""

from __future__ import annotations

import math

import numpy as np

from uavdef_jax.env.reward import ENEMY_DESTROYED, OUTCOME_NAMES

GUIDANCE_NAMES = ("pure_pursuit", "collision_course")


def wilson_interval(successes: int, trials: int, z: float = 1.959964) -> tuple[float, float]:
    """Wilson score interval (95% by default) for a binomial proportion."""
    if trials <= 0:
        return (0.0, 1.0)
    p = successes / trials
    denom = 1.0 + z * z / trials
    centre = (p + z * z / (2 * trials)) / denom
    half = z * math.sqrt(p * (1 - p) / trials + z * z / (4 * trials * trials)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


def _summary(outcome: np.ndarray, length: np.ndarray, crashes: np.ndarray) -> dict:
    """Counts, success rate and interval, mean length; None where there are no episodes."""
    episodes = int(outcome.size)
    successes = int(np.sum(outcome == ENEMY_DESTROYED))
    low, high = wilson_interval(successes, episodes)
    return {
        "episodes": episodes,
        "success_rate": successes / episodes if episodes else None,
        "success_ci95": [low, high],
        "outcomes": {
            name: int(np.sum(outcome == code)) for code, name in enumerate(OUTCOME_NAMES) if code
        },
        "mean_episode_length": float(np.mean(length)) if episodes else None,
        "crashed_uavs_per_episode": float(np.mean(crashes)) if episodes else None,
    }


def summarize_outcomes(outcomes) -> dict:
    """Overall and per-guidance-law summary of `EpisodeOutcomes` (JSON-ready)."""
    summary = _summary(outcomes.outcome, outcomes.length, outcomes.crashes)
    summary["per_guidance"] = {
        name: _summary(*(a[outcomes.guidance == code]
                         for a in (outcomes.outcome, outcomes.length, outcomes.crashes)))
        for code, name in enumerate(GUIDANCE_NAMES)
    }
    return summary
