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


def _actions_at_bound(at_bound: np.ndarray) -> dict:
    """Mean over episodes [E, 2] of the share of UAV-cycles at a bound; None without episodes."""
    if not len(at_bound):
        return {"a_par": None, "a_perp": None}
    a_par, a_perp = np.mean(at_bound, axis=0)
    return {"a_par": float(a_par), "a_perp": float(a_perp)}


def summarize_outcomes(outcomes) -> dict:
    """Overall and per-guidance-law summary of `EpisodeOutcomes` (JSON-ready).

    `actions_at_bound` is the mean over episodes of the share of UAV-cycles
    whose a_par (a_perp) was within 1% of its bound: a policy near 1 is
    bang-bang in that component, and a learned one stuck there has usually
    saturated its tanh (docs/tuning.md).
    """
    summary = _summary(outcomes.outcome, outcomes.length, outcomes.crashes)
    summary["actions_at_bound"] = _actions_at_bound(outcomes.at_bound)
    summary["per_guidance"] = {
        name: _summary(*(a[outcomes.guidance == code]
                         for a in (outcomes.outcome, outcomes.length, outcomes.crashes)))
        for code, name in enumerate(GUIDANCE_NAMES)
    }
    return summary


def student_t_975(dof: int) -> float:
    """The 97.5% quantile of Student's t with `dof` degrees of freedom (two-sided 95%).

    Exact to 3 decimals for dof <= 10; above, the Cornish-Fisher expansion
    z + (z^3 + z) / (4 dof) + (5 z^5 + 16 z^3 + 3 z) / (96 dof^2), off by < 0.002.
    """
    if dof < 1:
        raise ValueError(f"dof={dof} must be >= 1")
    exact = {1: 12.706, 2: 4.303, 3: 3.182, 4: 2.776, 5: 2.571, 6: 2.447, 7: 2.365,
             8: 2.306, 9: 2.262, 10: 2.228}
    if dof in exact:
        return exact[dof]
    z = 1.959964
    return z + (z**3 + z) / (4 * dof) + (5 * z**5 + 16 * z**3 + 3 * z) / (96 * dof**2)


def seed_spread(rates) -> dict:
    """Mean, std (ddof 1), min, max and the 95% t interval of the mean of per-seed rates.

    The interval treats seeds as the samples: it covers training randomness,
    not only the finite number of evaluation episodes. One seed has no spread
    (std 0, interval = the point).
    """
    rates = np.asarray(rates, np.float64)
    if rates.size == 0:
        raise ValueError("seed_spread needs at least one rate")
    mean = float(rates.mean())
    std = float(rates.std(ddof=1)) if rates.size > 1 else 0.0
    half = student_t_975(rates.size - 1) * std / math.sqrt(rates.size) if rates.size > 1 else 0.0
    return {"mean": mean, "std": std, "min": float(rates.min()), "max": float(rates.max()),
            "t_ci95": [max(0.0, mean - half), min(1.0, mean + half)]}
