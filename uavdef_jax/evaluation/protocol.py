"""The benchmark's statistics across seeds and scenarios (docs/protocol.md).

The aggregate statistics, stratified bootstrap intervals, probability of
improvement and performance profiles of Agarwal et al. (2021), "Deep RL at the
edge of the statistical precipice" (NeurIPS), as Gorsane et al. (2022),
"Towards a standardised performance evaluation protocol for cooperative MARL"
(NeurIPS) ask MARL results to report them; written from the paper's definitions
in NumPy and SciPy (rliable is not a dependency).

Scores are arrays `[num_runs, num_tasks]`: one row per run (a training seed,
or an evaluation seed for a method without training), one column per task (a
scenario, or a scenario and enemy guidance law), each a success rate in
[0, 1]. Every statistic also takes a leading axis of bootstrap resamples
`[reps, num_runs, num_tasks]` and then returns one value per resample, which is
how `stratified_bootstrap_ci` computes all its resamples at once.
"""

from __future__ import annotations

import numbers
from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.stats import norm, rankdata

from uavdef_jax.checks import check_seed, short_repr
from uavdef_jax.evaluation.stats import wilson_interval

BEST_SCORE = 1.0  # the optimality gap's target: every episode a success

Statistic = Callable[[np.ndarray], Any]  # scores [..., num_runs, num_tasks] -> [..., *shape]


def _float_array(values, name: str) -> np.ndarray:
    """`values` as a float64 array; ValueError naming `name` if they are not numbers."""
    try:
        return np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be an array of numbers: {error}") from None


def _filled(array: np.ndarray, name: str) -> np.ndarray:
    """`array` itself; ValueError naming `name` if it is empty or holds a NaN or infinity."""
    if array.size == 0:
        raise ValueError(f"{name} is empty (shape {array.shape}): give at least one value")
    for bad, label in ((np.isnan(array), "NaN"), (np.isinf(array), "an infinity")):
        if bad.any():
            index = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name} contains {label} at index {index}")
    return array


def _array(values, name: str) -> np.ndarray:
    """`values` as a non-empty float64 array of finite numbers (ValueError naming `name`)."""
    return _filled(_float_array(values, name), name)


def _scores(values, name: str = "scores", batched: bool = True) -> np.ndarray:
    """`values` checked as scores [num_runs, num_tasks] (with leading axes if `batched`)."""
    array = _float_array(values, name)
    if array.ndim < 2 or (array.ndim > 2 and not batched):
        expected = "[..., num_runs, num_tasks]" if batched else "2-D [num_runs, num_tasks]"
        raise ValueError(f"{name} must be {expected}, got {array.ndim}-D shape {array.shape}")
    return _filled(array, name)


def _value(array) -> float | np.ndarray:
    """A 0-d result as a float, others as arrays."""
    array = np.asarray(array, np.float64)
    return float(array) if array.ndim == 0 else array


def mean_score(scores) -> float | np.ndarray:
    """Mean of all run x task scores [..., num_runs, num_tasks] (= the mean over
    tasks of each task's mean over runs); a float, or one per leading index."""
    return _value(np.mean(_scores(scores), axis=(-2, -1)))


def median_score(scores) -> float | np.ndarray:
    """Median over tasks of each task's mean over runs, of scores [..., num_runs, num_tasks]
    (Agarwal et al.'s median; with one task, that task's mean)."""
    return _value(np.median(np.mean(_scores(scores), axis=-2), axis=-1))


def interquartile_mean(scores) -> float | np.ndarray:
    """IQM: the mean of the middle half of all run x task scores [..., num_runs, num_tasks] pooled.

    Of the n = num_runs * num_tasks sorted scores, floor(n / 4) are cut from each
    end and the rest averaged, with no fractional weights: the convention of
    `scipy.stats.trim_mean(scores, 0.25, axis=None)`, which is the call rliable
    (Agarwal et al.'s code) makes, so that our IQMs equal the published ones.
    When n is not a multiple of 4 it keeps slightly more than the middle 50%
    (5 scores: the middle 3); n < 4 keeps every score.
    """
    scores = _scores(scores)
    pooled = np.sort(scores.reshape(*scores.shape[:-2], -1), axis=-1)
    cut = pooled.shape[-1] // 4
    return _value(np.mean(pooled[..., cut:pooled.shape[-1] - cut], axis=-1))


def optimality_gap(scores) -> float | np.ndarray:
    """Mean shortfall below a perfect success rate, mean(max(1 - score, 0)), of scores
    [..., num_runs, num_tasks] (lower is better; success rates give 1 - mean)."""
    return _value(np.mean(np.maximum(BEST_SCORE - _scores(scores), 0.0), axis=(-2, -1)))


def _check_bootstrap(reps, confidence) -> None:
    if not isinstance(reps, numbers.Integral) or isinstance(reps, bool) or reps < 1:
        raise ValueError(f"reps={short_repr(reps)} is invalid: expected an integer >= 1")
    _check_confidence(confidence)


def _check_confidence(confidence) -> None:
    if not isinstance(confidence, numbers.Real) or not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence={short_repr(confidence)} is invalid: expected a number "
                         f"strictly between 0 and 1 (0.95 for a 95% interval)")


def _resample(scores: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """[reps, num_runs, num_tasks]: each task's runs drawn with replacement from that task's."""
    num_runs, num_tasks = scores.shape
    runs = rng.integers(num_runs, size=(reps, num_runs, num_tasks))
    return scores[runs, np.arange(num_tasks)]


def _percentile_interval(resampled: np.ndarray, confidence: float):
    """(low, high): the (1 -+ confidence) / 2 percentiles over the leading axis of resamples."""
    tail = 50.0 * (1.0 - confidence)
    low, high = np.percentile(resampled, [tail, 100.0 - tail], axis=0)
    return _value(low), _value(high)


def stratified_bootstrap_ci(scores, statistic: Statistic, reps: int = 2000,
                            confidence: float = 0.95, seed: int = 0):
    """(point, low, high): `statistic` of scores [num_runs, num_tasks] and its percentile
    bootstrap interval.

    Each of the `reps` resamples draws num_runs runs with replacement within
    every task independently (stratified: a task's column only ever holds that
    task's scores), all at once from `numpy.random.default_rng(seed)`, so the
    interval is a function of (scores, statistic, reps, confidence, seed).
    `statistic` maps [..., num_runs, num_tasks] to one value, or one array of
    fixed shape, per leading index (`mean_score`, `median_score`,
    `interquartile_mean`, `optimality_gap` do); point, low and high have that
    shape (floats for one value). Memory: reps * num_runs * num_tasks floats.

    Raises ValueError for scores that are not a non-empty 2-D array of finite
    numbers, reps < 1, confidence outside (0, 1), an invalid seed, or a
    statistic whose resampled values do not have the point's shape per resample.
    """
    scores = _scores(scores, batched=False)
    _check_bootstrap(reps, confidence)
    rng = np.random.default_rng(check_seed(seed))
    point = np.asarray(statistic(scores), np.float64)
    resampled = np.asarray(statistic(_resample(scores, reps, rng)), np.float64)
    if resampled.shape != (reps, *point.shape):
        raise ValueError(
            f"statistic gave shape {resampled.shape} on {reps} resamples "
            f"[reps, num_runs, num_tasks]; expected {(reps, *point.shape)}: it must reduce the "
            f"last two axes and keep the leading one")
    return (_value(point), *_percentile_interval(resampled, confidence))


AGGREGATES: dict[str, Statistic] = {
    "mean": mean_score,
    "median": median_score,
    "iqm": interquartile_mean,
    "optimality_gap": optimality_gap,
}


def aggregate(scores, reps: int = 2000, confidence: float = 0.95, seed: int = 0
              ) -> dict[str, dict[str, float]]:
    """Mean, median, IQM and optimality gap of scores [num_runs, num_tasks], each with its
    stratified bootstrap interval (`stratified_bootstrap_ci`, one set of resamples for all).

    Returns (JSON-ready) `{name: {"point": ..., "low": ..., "high": ...}}` for the
    names of `AGGREGATES`. Raises ValueError as `stratified_bootstrap_ci` does.
    """
    def all_aggregates(batch):
        return np.stack([np.asarray(f(batch)) for f in AGGREGATES.values()], axis=-1)

    point, low, high = stratified_bootstrap_ci(scores, all_aggregates, reps, confidence, seed)
    return {name: {"point": float(point[i]), "low": float(low[i]), "high": float(high[i])}
            for i, name in enumerate(AGGREGATES)}


def _method_pair(x, y) -> tuple[np.ndarray, np.ndarray]:
    x, y = _scores(x, "x", batched=False), _scores(y, "y", batched=False)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"x has {x.shape[1]} tasks and y has {y.shape[1]}: both must be "
                         f"[num_runs, num_tasks] over the same tasks, in the same order")
    return x, y


def _improvement(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """P(X > Y) of x [..., runs_x, tasks] and y [..., runs_y, tasks], averaged over tasks:
    per task the Mann-Whitney U of x over y (midranks: a tie counts 1/2) / (runs_x runs_y)."""
    runs_x, runs_y = x.shape[-2], y.shape[-2]
    ranks = rankdata(np.concatenate([x, y], axis=-2), axis=-2)
    wins = np.sum(ranks[..., :runs_x, :], axis=-2) - runs_x * (runs_x + 1) / 2
    return np.mean(wins / (runs_x * runs_y), axis=-1)


def probability_of_improvement(x, y) -> float:
    """P(X > Y): the chance that a run of method x beats a run of method y on a task,
    averaged over tasks (Agarwal et al.).

    x [runs_x, num_tasks] and y [runs_y, num_tasks] (run counts may differ). On
    each task every (x run, y run) pair scores 1 if x's is higher, 1/2 on a tie
    and 0 otherwise (the Mann-Whitney U / (runs_x runs_y)); the result is the
    mean over tasks, so P(X > Y) + P(Y > X) = 1. Raises ValueError for an
    empty, non-2-D or non-finite x or y, or different task counts.
    """
    return float(_improvement(*_method_pair(x, y)))


def probability_of_improvement_ci(x, y, reps: int = 2000, confidence: float = 0.95,
                                  seed: int = 0) -> tuple[float, float, float]:
    """(point, low, high): `probability_of_improvement(x, y)` and its percentile interval
    over `reps` stratified bootstrap resamples, x's runs and y's runs each drawn with
    replacement within every task, independently, from `numpy.random.default_rng(seed)`.

    Raises ValueError as `probability_of_improvement` and `stratified_bootstrap_ci` do.
    """
    x, y = _method_pair(x, y)
    _check_bootstrap(reps, confidence)
    rng = np.random.default_rng(check_seed(seed))
    resampled = _improvement(_resample(x, reps, rng), _resample(y, reps, rng))
    return (float(_improvement(x, y)), *_percentile_interval(resampled, confidence))


def performance_profile(scores, taus, reps: int = 2000, confidence: float = 0.95,
                        seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(profile, low, high), each [num_taus]: the fraction of all run x task scores
    [num_runs, num_tasks] strictly above each threshold of `taus` [num_taus] (Agarwal
    et al.'s score distribution), with its stratified bootstrap interval
    (`stratified_bootstrap_ci`).

    Raises ValueError for taus that are not a non-empty 1-D array of finite
    numbers, and as `stratified_bootstrap_ci` does.
    """
    taus = _float_array(taus, "taus")
    if taus.ndim != 1:
        raise ValueError(f"taus must be 1-D [num_taus], got shape {taus.shape}")
    taus = _filled(taus, "taus")

    def fraction_above(batch):
        return np.mean(batch[..., None] > taus, axis=(-3, -2))

    return stratified_bootstrap_ci(scores, fraction_above, reps, confidence, seed)


def _counts(values, name: str) -> np.ndarray:
    array = _array(values, name)
    if np.any(array < 0) or np.any(array != np.round(array)):
        raise ValueError(f"{name} must be counts, integers >= 0")
    return array.astype(np.int64)


def success_intervals(successes, episodes, confidence: float = 0.95) -> dict[str, np.ndarray]:
    """Success rates with Wilson intervals (`stats.wilson_interval`), per run and pooled.

    `successes` [num_runs, num_tasks] counts successful episodes out of
    `episodes` (an integer, or counts of the same shape: per guidance law they
    differ by run). Returns `rate`, `low`, `high` [num_runs, num_tasks] (`rate`
    is the scores of the other functions) and `pooled_rate`, `pooled_low`,
    `pooled_high` [num_tasks] over all runs' episodes together.

    Raises ValueError if successes is not a non-empty 2-D array of counts,
    episodes does not broadcast to it or has a count < 1 or below successes, or
    confidence is outside (0, 1).
    """
    successes = _counts(_scores(successes, "successes", batched=False), "successes")
    try:
        episodes = np.broadcast_to(_counts(episodes, "episodes"), successes.shape)
    except ValueError as error:
        raise ValueError(f"episodes must be a count or counts of successes' shape "
                         f"{successes.shape}: {error}") from None
    if np.any(episodes < 1) or np.any(successes > episodes):
        raise ValueError("episodes must be >= 1 and >= successes in every run and task")
    _check_confidence(confidence)
    z = float(norm.ppf(0.5 + confidence / 2))

    def wilson(wins: np.ndarray, trials: np.ndarray) -> np.ndarray:
        """[..., 2] intervals of counts of one shape."""
        return np.reshape([wilson_interval(int(w), int(n), z)
                           for w, n in zip(wins.ravel(), trials.ravel(), strict=True)],
                          (*wins.shape, 2))

    per_run = wilson(successes, episodes)
    pooled_wins, pooled_trials = successes.sum(axis=0), episodes.sum(axis=0)
    pooled = wilson(pooled_wins, pooled_trials)
    return {"rate": successes / episodes, "low": per_run[..., 0], "high": per_run[..., 1],
            "pooled_rate": pooled_wins / pooled_trials,
            "pooled_low": pooled[..., 0], "pooled_high": pooled[..., 1]}
