"""Evaluate a trained policy against the baselines on the same episodes; write the results.

`evaluate_run` is what `python -m uavdef_jax.evaluate` runs: the greedy policy of a
run or policy dir and every baseline play the episodes of one evaluation seed
(`evaluation_keys`); the result goes to `eval.json`, with a trajectory and the
training curves in `figures/`. `evaluate_baseline` plays a baseline alone
(`python -m uavdef_jax.rollout`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax

from uavdef_jax.baselines import POLICIES, Policy, get_policy, require_paper_observation
from uavdef_jax.checks import check_seed
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.evaluation.keys import evaluation_keys
from uavdef_jax.evaluation.outputs import check_output_dir
from uavdef_jax.evaluation.policies import (
    LoadedPolicy,
    evaluation_params,
    load_evaluated_policy,
)
from uavdef_jax.evaluation.report import write_json
from uavdef_jax.evaluation.rollouts import ParametricPolicy, record_episode, run_episodes
from uavdef_jax.evaluation.stats import summarize_outcomes
from uavdef_jax.planner import DEFAULT_CONFIG, PLANNER, PlannerConfig, planner_summary
from uavdef_jax.rundir import (
    EVAL_FILE,
    FIGURES_DIR,
    METRICS_FILE,
    eval_copy_file,
    is_policy_dir,
)
from uavdef_jax.viz import plot_trajectory
from uavdef_jax.viz.curves import (
    load_metrics,
    plot_parameter_stats,
    plot_training_curves,
    save_figure,
)

EVAL_ROOT = Path("runs") / "eval"  # default outputs of a policy dir: EVAL_ROOT / <its name>
LEARNED = "learned"

# How the learned policy's 95% interval relates to a baseline's: the verdict and its wording.
VERDICTS = {
    "better": "beats {names}",
    "worse": "is worse than {names}",
    "overlapping": "is not distinguishable from {names} (intervals overlap)",
}


def output_dir(loaded: LoadedPolicy, out_dir: str | Path | None = None) -> Path:
    """Where an evaluation of `loaded` writes: `out_dir`, else its run dir or EVAL_ROOT/<name>.

    Raises RunDirError if that is a file, a policy dir or inside one (a policy dir
    stays as exported), or inside a run's checkpoints/ or best_policy/
    (`check_output_dir`).
    """
    if out_dir is None:
        policy_dir = is_policy_dir(loaded.source)
        out_dir = EVAL_ROOT / loaded.source.resolve().name if policy_dir else loaded.source
    out_dir = Path(out_dir)
    check_output_dir(out_dir, "evaluate")
    return out_dir


def compare(learned: dict, baseline: dict) -> str:
    """A key of `VERDICTS`: "better"/"worse" when the 95% intervals are disjoint."""
    low, high = learned["success_ci95"]
    baseline_low, baseline_high = baseline["success_ci95"]
    if low > baseline_high:
        return "better"
    if high < baseline_low:
        return "worse"
    return "overlapping"


def evaluate_run(run_dir: str | Path | None, num_uavs: int | None = None,
                 episodes: int | None = None, seed: int = 0,
                 checkpoint: str | Path | None = None, figures: bool = True,
                 baselines: Sequence[str] | None = None,
                 out_dir: str | Path | None = None, num_devices: int = 1,
                 scenario: str | None = None) -> dict[str, Any]:
    """Evaluate a greedy policy and the baselines on the same episodes; write eval.json.

    Args:
        run_dir: a dir written by `run_training` (config.yaml, checkpoints/, metrics.csv),
            or None to evaluate the policy dir `checkpoint`.
        num_uavs: swarm size to evaluate at, 1..64 (default: the trained one).
        episodes: episodes per policy (default: the config's `train.eval_episodes`).
        seed: PRNG seed, an integer in [0, 2**32); every policy plays the episodes drawn
            from it.
        checkpoint: a checkpoint dir of the run or ``"best"`` (default: the run's
            latest); without `run_dir`, a policy dir written by `uavdef_jax.export`.
        figures: also write the trajectory, training-curve and parameter figures.
        baselines: names from `POLICIES` to compare with (default: all of them), and
            `PLANNER` for the PRIVILEGED planner (`uavdef_jax.planner`, default config;
            its summary says `"privileged": true`), which only runs when named.
        out_dir: the dir to write eval.json, eval_<num_uavs>uav.json and figures/ into
            (default: `output_dir`: the run dir, or `EVAL_ROOT/<policy dir name>`); never
            a file, inside a policy dir, or inside a run's checkpoints/ or best_policy/.
        num_devices: split the episodes over this many devices (the same results).
        scenario: a registered scenario to evaluate in (`evaluation_params`; default:
            the env the policy was trained in).

    Returns:
        The JSON-ready result that was written to `out_dir/eval.json` and
        `out_dir/eval_<num_uavs>uav.json` (`eval_<scenario>.json` with a scenario):
        `learned` and `baselines[name]` summaries (`summarize_outcomes`),
        `comparison[name]` (a `VERDICTS` key),
        the settings, `files` written and `notes` on anything skipped.

    Raises:
        RunDirError, ConfigError: no usable run in `run_dir` and no policy dir, or
            an `out_dir` that `output_dir` refuses.
        CheckpointError: no, partial or incompatible checkpoint or policy dir.
        ValueError: `num_uavs` outside 1..64, `episodes` < 1, a `seed` outside [0, 2**32),
            an unknown baseline, or a scenario the policy cannot play.
        OSError: a path the OS refuses (a name too long), or a failed write.
    """
    check_seed(seed)
    baseline_policies = {name: get_policy(name) for name in
                         (POLICIES if baselines is None else baselines) if name != PLANNER}
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    loaded = load_evaluated_policy(run_dir, checkpoint)
    out_dir = output_dir(loaded, out_dir)
    config = loaded.config
    episodes = config.train.eval_episodes if episodes is None else episodes
    params = evaluation_params(config.env, scenario, num_uavs)
    num_uavs = params.num_uavs
    env = UAVDefenseEnv()
    key_eval, key_plot = evaluation_keys(seed)
    notes = []
    start = time.perf_counter()
    learned = summarize_outcomes(run_episodes(env, loaded.greedy, params, key_eval, episodes,
                                              num_devices, loaded.actor_params))
    baseline_summaries = {}
    try:
        require_paper_observation(params)
    except ValueError as error:
        notes.append(f"baselines skipped: {error}")
    else:
        baseline_summaries = {
            name: summarize_outcomes(run_episodes(env, baseline, params, key_eval, episodes,
                                                  num_devices))
            for name, baseline in baseline_policies.items()}
    if baselines is not None and PLANNER in baselines:
        baseline_summaries[PLANNER] = planner_summary(env, params, key_eval, episodes)
    result = {
        "run_dir": None if run_dir is None else str(run_dir),
        "policy_dir": str(loaded.source) if run_dir is None else None,
        "out_dir": str(out_dir),
        "checkpoint": str(loaded.checkpoint),
        "checkpoint_chunks": loaded.meta.get("chunks"),
        "num_uavs": num_uavs,
        "train_num_uavs": config.env.num_uavs,
        "scenario": scenario or config.env.scenario or None,
        "episodes": episodes,
        "seed": seed,
        LEARNED: learned,
        "baselines": baseline_summaries,
        "comparison": {name: compare(learned, s) for name, s in baseline_summaries.items()},
        "seconds_including_compile": time.perf_counter() - start,
        "files": [],
        "notes": notes,
    }
    if figures:
        result["files"] += write_figures(out_dir, loaded, params, key_plot, notes)
    eval_path, copy_path = out_dir / EVAL_FILE, out_dir / eval_copy_file(num_uavs, scenario)
    result["files"] += [str(eval_path), str(copy_path)]
    write_json(eval_path, result)
    write_json(copy_path, result)
    return result


def write_figures(out_dir: Path, loaded: LoadedPolicy, params: EnvParams, key: jax.Array,
                  notes: list[str]) -> list[str]:
    """Write one recorded greedy episode of `loaded` and the training figures of its source.

    Figures go to `out_dir/figures/`; without a readable metrics.csv in
    `loaded.source` the training figures are skipped and a note is appended
    to `notes`. Returns the paths written.
    """
    directory = out_dir / FIGURES_DIR
    paths = [plot_episode(loaded.greedy, params, key,
                          directory / f"trajectory_{params.num_uavs}uav.png",
                          f"{LEARNED}, {params.num_uavs} UAVs: ", loaded.actor_params)]
    try:
        metrics = load_metrics(loaded.source / METRICS_FILE)
    except (OSError, ValueError) as error:
        notes.append(f"training figures skipped: {error}")
    else:
        paths.append(save_figure(plot_training_curves(metrics), directory / "training_curves.png"))
        paths.append(save_figure(plot_parameter_stats(metrics),
                                 directory / "parameter_stats.png"))
    return [str(path) for path in paths]


def plot_episode(policy: Policy | ParametricPolicy, params: EnvParams, key: jax.Array,
                 path: str | Path, title: str, policy_params: Any = None) -> Path:
    """Record one episode of `policy` (`record_episode`) and draw it to `path`."""
    trajectory = record_episode(UAVDefenseEnv(), policy, params, key, policy_params)
    return plot_trajectory(trajectory, path, title=title)


def evaluate_baseline(name: str, params: EnvParams, episodes: int, seed: int = 0,
                      num_devices: int = 1) -> dict[str, Any]:
    """Summary (`summarize_outcomes`) of baseline `name` on `episodes` episodes of
    evaluation seed `seed`: the episodes `evaluate_run` plays with the same seed.

    Raises ValueError for an unknown baseline, or params whose observation the
    baselines cannot read (`require_paper_observation`).
    """
    policy = get_policy(name)
    require_paper_observation(params)
    start = time.perf_counter()
    summary = summarize_outcomes(run_episodes(UAVDefenseEnv(), policy, params,
                                              evaluation_keys(seed)[0], episodes, num_devices))
    summary.update(policy=name, num_uavs=params.num_uavs, seed=seed,
                   seconds_including_compile=time.perf_counter() - start)
    return summary


def evaluate_planner(params: EnvParams, episodes: int, seed: int = 0,
                     config: PlannerConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """`planner_summary` (PRIVILEGED) on `episodes` episodes of evaluation seed `seed`:
    the episodes `evaluate_baseline` and `evaluate_run` play with the same seed."""
    start = time.perf_counter()
    summary = planner_summary(UAVDefenseEnv(), params, evaluation_keys(seed)[0], episodes,
                              config)
    summary.update(policy=PLANNER, num_uavs=params.num_uavs, seed=seed,
                   seconds_including_compile=time.perf_counter() - start)
    return summary


def plot_baseline_episode(name: str, params: EnvParams, path: str | Path, seed: int = 0) -> Path:
    """Draw to `path` the recorded episode of evaluation seed `seed` played by baseline `name`."""
    return plot_episode(get_policy(name), params, evaluation_keys(seed)[1], path,
                        title=f"{name}: ")


def format_comparison(result: dict[str, Any]) -> str:
    """Two lines: learned success with its interval vs each baseline, and the verdicts."""
    learned = result[LEARNED]
    low, high = learned["success_ci95"]
    head = f"{LEARNED} {learned['success_rate']:.1%} [{100 * low:.1f}, {100 * high:.1f}]"
    if not result["baselines"]:
        return f"{head}; no baselines"
    ranked = sorted(result["baselines"].items(), key=lambda item: -item[1]["success_rate"])

    def label(name: str) -> str:
        return f"{name} (privileged)" if result["baselines"][name].get("privileged") else name

    scores = ", ".join(f"{label(name)} {s['success_rate']:.1%}" for name, s in ranked)
    groups: dict[str, list[str]] = {}
    for name, _ in ranked:
        groups.setdefault(result["comparison"][name], []).append(label(name))
    verdicts = "; ".join(VERDICTS[verdict].format(names=" and ".join(names))
                         for verdict, names in groups.items())
    return (f"{head} vs {scores}\n"
            f"the {LEARNED} policy {verdicts} (95% Wilson intervals, "
            f"{result['episodes']} episodes each)")
