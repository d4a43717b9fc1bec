"""The benchmark's statistics (`evaluation.protocol`), against values worked out by hand."""

from __future__ import annotations

import itertools
import json
import re
from pathlib import Path

import jax
import numpy as np
import pytest
from scipy.stats import trim_mean

from uavdef_jax.evaluation import (
    aggregate,
    evaluation_keys,
    interquartile_mean,
    mean_score,
    median_score,
    optimality_gap,
    performance_profile,
    probability_of_improvement,
    probability_of_improvement_ci,
    stratified_bootstrap_ci,
    success_intervals,
)
from uavdef_jax.evaluation.rollouts import EpisodeOutcomes
from uavdef_jax.evaluation.stats import summarize_outcomes
from uavdef_jax.training.runner import greedy_eval_key

PROTOCOL_DOC = Path(__file__).resolve().parents[1] / "docs" / "protocol.md"

# Two runs of three tasks. Task means over runs: 0.3, 0.7, 1.0.
SCORES = np.array([[0.2, 0.6, 1.0],
                   [0.4, 0.8, 1.0]])


def test_aggregates_by_hand():
    assert mean_score(SCORES) == pytest.approx(2 / 3)  # (0.3 + 0.7 + 1.0) / 3
    assert median_score(SCORES) == pytest.approx(0.7)  # median of 0.3, 0.7, 1.0
    # sorted 0.2 0.4 0.6 0.8 1 1; cut 6 // 4 = 1 each end: (0.4 + 0.6 + 0.8 + 1) / 4
    assert interquartile_mean(SCORES) == pytest.approx(0.7)
    # shortfalls 0.8 0.4 0 0.6 0.2 0 -> 2.0 / 6
    assert optimality_gap(SCORES) == pytest.approx(1 / 3)
    assert optimality_gap([[1.2, 0.5]]) == pytest.approx(0.25)  # (0 + 0.5) / 2: no credit above 1


def test_iqm_by_hand():
    # 8 scores sorted 0 .1 .2 .3 .4 .6 .9 1; cut 2 each end: (.2 + .3 + .4 + .6) / 4 = .375
    assert interquartile_mean([[0.1, 0.9], [0.2, 0.3], [0.4, 0.6], [1.0, 0.0]]) == \
        pytest.approx(0.375)
    # 5 scores: cut floor(5 / 4) = 1 each end, no fractional weights: (1 + 2 + 3) / 3 = 2
    assert interquartile_mean([[0.0], [1.0], [2.0], [3.0], [10.0]]) == pytest.approx(2.0)
    # 3 scores: nothing cut, (0 + 1 + 5) / 3 = 2
    assert interquartile_mean([[0.0, 1.0, 5.0]]) == pytest.approx(2.0)


def test_iqm_agrees_with_scipy_trim_mean():
    rng = np.random.default_rng(3)
    for runs, tasks in itertools.product(range(1, 6), range(1, 5)):
        scores = rng.random((runs, tasks)).round(1)  # with ties
        assert interquartile_mean(scores) == pytest.approx(trim_mean(scores, 0.25, axis=None))
    batch = rng.random((7, 5, 3))
    np.testing.assert_allclose(interquartile_mean(batch),
                               [trim_mean(b, 0.25, axis=None) for b in batch])


# x [2 runs, 2 tasks], y [3 runs, 2 tasks].
X = np.array([[3.0, 0.5],
              [1.0, 0.5]])
Y = np.array([[2.0, 0.5],
              [1.0, 0.2],
              [0.0, 0.9]])


def test_probability_of_improvement_by_hand():
    # task 0: 3 beats 2, 1, 0 (3); 1 vs 2, 1, 0 -> 0 + 1/2 + 1; 4.5 / 6 = 0.75
    # task 1: each 0.5 vs 0.5, 0.2, 0.9 -> 1/2 + 1 + 0; 3 / 6 = 0.5
    assert probability_of_improvement(X, Y) == pytest.approx((0.75 + 0.5) / 2)
    assert probability_of_improvement(Y, X) == pytest.approx(1 - 0.625)
    assert probability_of_improvement(X, X) == pytest.approx(0.5)


def test_probability_of_improvement_is_the_mean_pairwise_comparison():
    rng = np.random.default_rng(4)
    x, y = rng.random((4, 6)).round(1), rng.random((7, 6)).round(1)  # many ties
    pairs = np.sign(x[:, None, :] - y[None, :, :])  # [4, 7, 6]: 1 win, 0 tie, -1 loss
    assert probability_of_improvement(x, y) == pytest.approx(np.mean((pairs + 1) / 2))


def test_performance_profile_by_hand():
    scores = [[0.0, 0.5], [1.0, 0.5]]
    # > -0.1: all 4; > 0: 0.5 1 0.5 (3); > 0.5: 1 (1); > 1: none (strictly above)
    profile, low, high = performance_profile(scores, [-0.1, 0.0, 0.5, 1.0])
    np.testing.assert_allclose(profile, [1.0, 0.75, 0.25, 0.0])
    assert np.all(low <= profile) and np.all(profile <= high)
    # task 0 resamples {0, 0}, {0, 1}, {1, 1}; task 1 is always {0.5, 0.5}: above 0.5 only
    # task 0's ones, 0 to 2 of 4 scores
    assert (low[2], high[2]) == (0.0, 0.5)


def test_bootstrap_of_two_runs_by_hand():
    # One task, runs 0 and 1: a resample's mean is 0, 0.5 or 1 with chances 1/4, 1/2, 1/4,
    # so the 2.5% and 97.5% percentiles are 0 and 1, and the 30% and 70% ones both 0.5.
    assert stratified_bootstrap_ci([[0.0], [1.0]], mean_score) == (0.5, 0.0, 1.0)
    assert stratified_bootstrap_ci([[0.0], [1.0]], mean_score, confidence=0.4) == (0.5, 0.5, 0.5)
    # One run per task: every resample is the scores themselves.
    assert stratified_bootstrap_ci([[0.3, 0.9]], mean_score) == pytest.approx((0.6, 0.6, 0.6))


def _beta_scores(runs: int, seed: int) -> np.ndarray:
    return np.random.default_rng(seed).beta([2, 5, 8, 20], 2, size=(runs, 4))


def _widths(scores: np.ndarray) -> np.ndarray:
    return np.array([stat["high"] - stat["low"] for stat in aggregate(scores).values()])


def test_intervals_bracket_the_point_and_shrink_with_runs():
    scores = _beta_scores(5, 0)
    for stat in aggregate(scores).values():
        assert stat["low"] <= stat["point"] <= stat["high"]
        assert stat["low"] < stat["high"]
    point, low, high = probability_of_improvement_ci(scores, _beta_scores(6, 1))
    assert low <= point <= high and low < high
    assert np.all(_widths(_beta_scores(80, 2)) < _widths(scores))


def test_intervals_are_deterministic_under_the_seed():
    x, y = _beta_scores(5, 0), _beta_scores(5, 1)
    assert aggregate(x, seed=7) == aggregate(x, seed=7)
    assert aggregate(x, seed=7) != aggregate(x, seed=8)
    improvement = probability_of_improvement_ci
    assert improvement(x, y, seed=7) == improvement(x, y, seed=7)
    assert improvement(x, y, seed=7) != improvement(x, y, seed=8)
    # aggregate resamples once for all its statistics: the same intervals as one at a time
    stat = aggregate(x, seed=7)["iqm"]
    assert (stat["point"], stat["low"], stat["high"]) == stratified_bootstrap_ci(
        x, interquartile_mean, seed=7)
    json.dumps(aggregate(x))


def test_resamples_stay_within_their_task():
    scores = 10.0 * np.arange(3) + np.arange(4)[:, None]  # task j holds 10 j + run
    seen = []

    def spy(batch):
        seen.append(batch)
        return mean_score(batch)

    stratified_bootstrap_ci(scores, spy, reps=500)
    resampled = seen[-1]
    assert resampled.shape == (500, 4, 3)
    assert np.all(resampled // 10 == np.arange(3))  # a task's column holds only its own runs
    assert any(len(np.unique(column)) < 4 for column in resampled[:, :, 0])  # with replacement


def test_probability_of_improvement_resamples_within_tasks():
    # x wins task 0 and loses task 1 in every run: any within-task resample gives 1/2;
    # pooling tasks before resampling would not.
    x = np.array([[1.0, 0.0]] * 4)
    y = np.array([[0.0, 1.0]] * 5)
    assert probability_of_improvement_ci(x, y) == (0.5, 0.5, 0.5)


def test_success_intervals_by_hand():
    result = success_intervals([[9, 4], [10, 5]], [[10, 5], [10, 6]])
    np.testing.assert_allclose(result["rate"], [[0.9, 0.8], [1.0, 5 / 6]])
    # task 0 pooled 19 / 20, Wilson with z = 1.96: denominator 1 + z^2 / 20 = 1.19207,
    # centre (0.95 + z^2 / 40) / 1.19207 = 0.87750,
    # half z sqrt(0.95 * 0.05 / 20 + z^2 / 1600) / 1.19207 = 0.11363
    assert result["pooled_rate"][0] == pytest.approx(0.95)
    assert result["pooled_low"][0] == pytest.approx(0.76387, abs=1e-4)
    assert result["pooled_high"][0] == pytest.approx(0.99113, abs=1e-4)
    assert result["pooled_rate"][1] == pytest.approx(9 / 11)
    assert np.all(result["low"] < result["rate"])
    assert result["high"][1, 0] == pytest.approx(1.0)  # 10 of 10: the upper end is 1


@pytest.mark.parametrize("call, match", [
    (lambda: interquartile_mean([]), "scores must be"),
    (lambda: interquartile_mean([0.5, 0.6]), r"scores must be \[\.\.\., num_runs"),
    (lambda: interquartile_mean(np.zeros((0, 3))), "scores is empty"),
    (lambda: mean_score([[0.5, np.nan]]), r"scores contains NaN at index \(0, 1\)"),
    (lambda: median_score([[0.5], [np.inf]]), "scores contains an infinity"),
    (lambda: optimality_gap([["a", "b"]]), "scores must be an array of numbers"),
    (lambda: mean_score([[0.5, 0.6], [0.7]]), "scores must be an array of numbers"),
    (lambda: aggregate(np.zeros((2, 2, 2))), "scores must be 2-D"),
    (lambda: aggregate(SCORES, reps=0), "reps=0"),
    (lambda: aggregate(SCORES, reps=2.5), "reps=2.5"),
    (lambda: aggregate(SCORES, confidence=1.0), "confidence=1.0"),
    (lambda: aggregate(SCORES, confidence=0), "confidence=0"),
    (lambda: aggregate(SCORES, confidence=float("nan")), "confidence=nan"),
    (lambda: aggregate(SCORES, seed=-1), "seed=-1"),
    (lambda: stratified_bootstrap_ci(SCORES, np.mean), "statistic gave shape"),
    (lambda: probability_of_improvement(X, Y[:, :1]), "x has 2 tasks and y has 1"),
    (lambda: probability_of_improvement([[]], Y), "x is empty"),
    (lambda: probability_of_improvement_ci(X, [[0.1, np.nan]]), "y contains NaN"),
    (lambda: probability_of_improvement_ci(X, Y, reps=-3), "reps=-3"),
    (lambda: performance_profile(SCORES, [[0.5]]), "taus must be 1-D"),
    (lambda: performance_profile(SCORES, []), "taus is empty"),
    (lambda: performance_profile(SCORES, [0.5, np.nan]), "taus contains NaN"),
    (lambda: success_intervals([[3]], 2), "episodes must be >= 1 and >= successes"),
    (lambda: success_intervals([[0]], 0), "episodes must be >= 1"),
    (lambda: success_intervals([[1.5]], 2), "successes must be counts"),
    (lambda: success_intervals([[-1]], 2), "successes must be counts"),
    (lambda: success_intervals([[1, 2]], [3, 3, 3]), "episodes must be a count or counts"),
    (lambda: success_intervals([[1]], 2, confidence=95), "confidence=95"),
])
def test_bad_input_is_refused_by_name(call, match):
    with pytest.raises(ValueError, match=match):
        call()


def test_selection_episodes_are_not_evaluation_episodes():
    # The reset keys of the first 10,000 episodes (`play_first_episodes` splits its key
    # into 1 + episodes) of the greedy selection of training seeds 0-4 and of
    # evaluation seeds 0-4: no key in common, between any two of the ten.
    def reset_keys(key):
        return {tuple(k) for k in np.asarray(jax.random.key_data(
            jax.random.split(key, 10_001)[1:])).tolist()}

    streams = [greedy_eval_key(s) for s in range(5)] + [evaluation_keys(s)[0] for s in range(5)]
    keys = [reset_keys(key) for key in streams]
    assert len(set().union(*keys)) == sum(map(len, keys)) == 10 * 10_000


def test_the_docs_example_runs_on_a_sweep_eval_json(tmp_path, capsys):
    rng = np.random.default_rng(5)

    def summary(success: float) -> dict:  # 40 episodes of outcome 1 (success) or 2
        n = 40
        outcome = np.where(rng.random(n) < success, 1, 2)
        return summarize_outcomes(EpisodeOutcomes(
            outcome, rng.integers(0, 2, n), np.full(n, 50), np.zeros(n, np.int64),
            at_bound=np.zeros((n, 2))))

    sweep = {"seeds": [0, 1, 2], "sizes": {
        size: {"seeds": {str(s): summary(p) for s in range(3)}}
        for size, p in (("5", 0.9), ("30", 0.6))}}
    path = tmp_path / "sweep_eval.json"
    path.write_text(json.dumps(sweep))
    (example,) = re.findall(r"```python\n(.*?)```", PROTOCOL_DOC.read_text(), flags=re.DOTALL)
    exec(example.replace("runs/default-seeds/sweep_eval.json", str(path)), {})
    printed = capsys.readouterr().out
    assert all(name in printed for name in ("'mean'", "'median'", "'iqm'", "'optimality_gap'"))
