"""Policy evaluation: trained policies, batched rollouts, success rates with intervals.

`rollouts` plays a policy (a baseline, or a parametric one such as the greedy
actor with its parameters as an argument) on a batch of episodes; `stats`
summarises the outcomes; `keys` is the evaluation's own PRNG stream;
`protocol` has the benchmark's statistics across seeds and scenarios (IQM,
stratified bootstrap intervals, probability of improvement, performance
profiles; docs/protocol.md);
`policies` loads trained policies from run dirs, checkpoints and exported
policy dirs; `run`, `sweep_eval`, `paper_figures` and `export` are the
libraries behind the commands `uavdef_jax.evaluate`, `.experiments.sweep_eval`,
`.experiments.figures` and `uavdef_jax.export`; `report` formats and writes results.
"""

from uavdef_jax.evaluation.keys import EVALUATION_STREAM, evaluation_keys
from uavdef_jax.evaluation.protocol import (
    aggregate,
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
from uavdef_jax.evaluation.rollouts import (
    EpisodeOutcomes,
    ParametricPolicy,
    Trajectory,
    play_first_episodes,
    record_episode,
    run_episodes,
)
from uavdef_jax.evaluation.stats import summarize_outcomes, wilson_interval

__all__ = [
    "EVALUATION_STREAM",
    "EpisodeOutcomes",
    "ParametricPolicy",
    "Trajectory",
    "aggregate",
    "evaluation_keys",
    "interquartile_mean",
    "mean_score",
    "median_score",
    "optimality_gap",
    "performance_profile",
    "play_first_episodes",
    "probability_of_improvement",
    "probability_of_improvement_ci",
    "record_episode",
    "run_episodes",
    "stratified_bootstrap_ci",
    "success_intervals",
    "summarize_outcomes",
    "wilson_interval",
]
