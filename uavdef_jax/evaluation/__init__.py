"""Policy evaluation: trained policies, batched rollouts, success rates with intervals.

`rollouts` plays a policy (a baseline, or a parametric one such as the greedy
actor with its parameters as an argument) on a batch of episodes; `stats`
summarises the outcomes; `keys` is the evaluation's own PRNG stream;
`policies` loads trained policies from run dirs, checkpoints and exported
policy dirs; `run`, `sweep_eval`, `paper_figures` and `export` are the
libraries behind the commands `uavdef_jax.evaluate`, `.experiments.sweep_eval`,
`.experiments.figures` and `uavdef_jax.export`; `report` formats and writes results.
"""

from uavdef_jax.evaluation.keys import EVALUATION_STREAM, evaluation_keys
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
    "evaluation_keys",
    "play_first_episodes",
    "record_episode",
    "run_episodes",
    "summarize_outcomes",
    "wilson_interval",
]
