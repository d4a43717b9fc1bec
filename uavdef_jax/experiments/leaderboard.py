"""The leaderboard: every method on every scenario, under one protocol (docs/protocol.md).

    python -m uavdef_jax.experiments.leaderboard [--scenarios NAME ...] \
        [--methods random pursuit intercept planner learner ippo mappo generalist] \
        [--seeds 0 1 2] \
        [--episodes 10000] [--planner-episodes 1000] [--run-root runs/leaderboard] \
        [--out docs/leaderboard.md] [--json docs/leaderboard.json] \
        [--figure docs/figures/leaderboard.png]

For each scenario of `uavdef_jax.scenarios.SCENARIOS` (or those named), in ladder order:

- the baselines (random, pursuit, intercept) play `--episodes` episodes of evaluation
  seed 0;
- the privileged planner (`uavdef_jax.planner`, it reads the true state: a ceiling
  estimate, never a learner) plays the first `--planner-episodes` of them;
- each learner of `LEARNER_CONFIGS` (`learner`: the default DDPG/TD3 learner of
  configs/default.yaml; `ippo` and `mappo`: configs/ppo.yaml and configs/mappo.yaml) trains
  on the scenario with the scenario's budget of `LEARNER_BUDGETS` (the same for every
  learner), `--seeds` in one vmapped program into `<run-root>/<scenario>/seed_<s>/` (the
  default learner) or `<run-root>/<method>/<scenario>/seed_<s>/`, and each seed's best
  greedy policy (selected on its own greedy-evaluation episodes) plays the same
  `--episodes` episodes;
- the generalist (configs/generalist.yaml: the default learner trained once, on episodes
  that each draw one of the ladder's scenarios) trains `--seeds` into
  `<run-root>/generalist/` on its first scenario, and each seed's best policy plays every
  scenario it was trained on at that scenario's swarm size, beside the specialist (the
  default learner trained on that scenario alone).

Every result is kept in the JSON as soon as it exists, with the settings that made it; a
later call skips what is done (training resumes where it stopped), so the command can be
interrupted and called again. A learner whose budget changed trains again: move its old
`<run-root>/<scenario>/` away first (training refuses a run dir of another config).
It writes the Markdown leaderboard, the JSON and a figure.
On bad input it prints one line `uavdef-leaderboard: error: ...` and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from uavdef_jax import cli
from uavdef_jax.checks import check_seeds
from uavdef_jax.config import Config, ConfigError, load_config
from uavdef_jax.devices import DeviceError, cpu_model
from uavdef_jax.evaluation.protocol import aggregate, probability_of_improvement_ci
from uavdef_jax.evaluation.report import positive_int, write_json
from uavdef_jax.evaluation.run import evaluate_baseline, evaluate_planner
from uavdef_jax.evaluation.stats import GUIDANCE_NAMES
from uavdef_jax.evaluation.sweep_eval import evaluate_sweep
from uavdef_jax.files import check_output_file, write_text_atomically
from uavdef_jax.rundir import METRICS_FILE, RunDirError, seed_dirs
from uavdef_jax.scenarios import SCENARIOS
from uavdef_jax.training.checkpoint import BEST, CheckpointError
from uavdef_jax.training.metrics import MetricsLog

COMMAND = "uavdef_jax.experiments.leaderboard"
HEURISTICS = ("random", "pursuit", "intercept")
PLANNER, LEARNER = "planner", "learner"
CONFIGS_DIR = Path(__file__).resolve().parents[2] / "configs"
# Each learner method and the config it trains; `learner` is the default DDPG/TD3 learner.
LEARNER_CONFIGS = {LEARNER: CONFIGS_DIR / "default.yaml", "ippo": CONFIGS_DIR / "ppo.yaml",
                   "mappo": CONFIGS_DIR / "mappo.yaml"}
GENERALIST = "generalist"
GENERALIST_CONFIG = CONFIGS_DIR / "generalist.yaml"
LEARNERS = (*LEARNER_CONFIGS, GENERALIST)  # the methods that train seeds
LEARNER_LABELS = {LEARNER: "learner (DDPG/TD3)", "ippo": "IPPO", "mappo": "MAPPO",
                  GENERALIST: "generalist (DDPG/TD3, one policy)"}
METHODS = (*HEURISTICS, PLANNER, *LEARNERS)
EVALUATION_SEED = 0  # every method plays the episodes of this evaluation seed

# Every learner's budget per scenario: (train.total_env_steps, train.num_envs); the default
# config's own (4.48M env steps at 4096 env slots) unless a scenario says otherwise. The
# PPO learners get the same env steps as the default learner (not their own config's
# 6.29M), so that the board compares learners at one budget per scenario.
# - paper-5uav-v1 and fast-enemy-5uav-v1: half of it; the default learner passes 99%
#   greedy success within its first fifth on the paper's task (README, "Results"); on
#   fast-enemy-5uav-v1 no seed was still improving at the half budget (docs/tuning.md).
# - hard-2uav-v1 and lone-1uav-v1: 2x and 4x, so that their agent steps (2 and 1 UAVs)
#   come near the default's at 3-5 UAVs; at 4.48M env steps all three seeds of
#   lone-1uav-v1 were still improving (13-32% greedy success, docs/tuning.md).
# - low-kill-3uav-v1: 2x; at 4.48M env steps one seed of three was still improving (its
#   greedy success 0.28 at chunk 10 of 20 and 0.53 at chunk 20, docs/tuning.md).
# - sparse-kill-30uav-v1: 30 UAVs make every env step 6x the agent steps of 5: 1024 env
#   slots and 1.23M env steps hold its agent steps to 1.6x the default's and its run to
#   3292 s, the board to 3.82 hours (a 1.64M-step budget would have taken about 4,350 s,
#   over the 4 hours). Two of its seeds end still improving, slowly (docs/tuning.md).
DEFAULT_BUDGET = (4_480_000, 4096)
LEARNER_BUDGETS: dict[str, tuple[int, int]] = {
    "paper-5uav-v1": (2_240_000, 4096),
    "fast-enemy-5uav-v1": (2_240_000, 4096),
    "hard-2uav-v1": (8_960_000, 4096),
    "low-kill-3uav-v1": (8_960_000, 4096),
    "lone-1uav-v1": (17_920_000, 4096),
    "sparse-kill-30uav-v1": (1_228_800, 1024),
}
# A learner counts as still improving when the best greedy success of its last quarter
# of chunks beats the best before it by more than this many binomial standard errors.
IMPROVING_SE = 2.0


def learner_config(scenario: str, method: str = LEARNER) -> Config:
    """The config of learner `method` (`LEARNER_CONFIGS`) trained on `scenario`, with the
    scenario's `LEARNER_BUDGETS` budget."""
    total_env_steps, num_envs = LEARNER_BUDGETS.get(scenario, DEFAULT_BUDGET)
    return load_config(LEARNER_CONFIGS[method],
                       [f"env.scenario={scenario}",
                        f"env.num_uavs={SCENARIOS[scenario].num_uavs}",
                        f"train.total_env_steps={total_env_steps}",
                        f"train.num_envs={num_envs}"])


def generalist_config() -> Config:
    """The generalist's config (configs/generalist.yaml), trained once for every scenario."""
    return load_config(GENERALIST_CONFIG)


def generalist_scenarios(config: Config) -> list[str]:
    """The scenarios the generalist's episodes draw from (it plays only those)."""
    drawn = config.env.randomize.get("scenario", {}).get("choice", ())
    return [name for name in SCENARIOS if name in drawn]


def greedy_curve(rows: Sequence[dict[str, str]]) -> list[tuple[int, float]]:
    """(env steps, greedy success) of every metrics.csv row that has one."""
    return [(int(row["env_steps"]), float(row["greedy_success_rate"]))
            for row in rows if row.get("greedy_success_rate")]


def still_improving(curve: Sequence[tuple[int, float]], episodes: int) -> dict[str, Any]:
    """Whether the best greedy success of the last quarter of `curve` beats the best
    before it by more than `IMPROVING_SE` standard errors of `episodes` episodes."""
    rates = [rate for _, rate in curve]
    if len(rates) < 4:
        return {"improving": None, "why": f"only {len(rates)} greedy evaluations"}
    split = len(rates) - len(rates) // 4
    before, last = max(rates[:split]), max(rates[split:])
    error = math.sqrt(max(before * (1 - before), 1 / episodes) / episodes)
    return {"improving": bool(last - before > IMPROVING_SE * error),
            "best_before_last_quarter": before, "best_in_last_quarter": last,
            "standard_error": error}


def _heuristic(policy: str, scenario: str, episodes: int) -> dict[str, Any]:
    params = SCENARIOS[scenario].make_params()
    return {"kind": "heuristic", "episodes": episodes,
            "summary": evaluate_baseline(policy, params, episodes, EVALUATION_SEED)}


def _planner(scenario: str, episodes: int) -> dict[str, Any]:
    summary = evaluate_planner(SCENARIOS[scenario].make_params(), episodes, EVALUATION_SEED)
    return {"kind": "privileged planner", "privileged": True, "episodes": episodes,
            "planner": summary["planner"], "compute": summary["compute"], "summary": summary}


def learner_run_dir(run_root: Path, method: str, scenario: str) -> Path:
    """Where learner `method` trains on `scenario`: the default learner's runs keep the
    board's first layout, `<run_root>/<scenario>`; the others `<run_root>/<method>/<scenario>`."""
    return run_root / scenario if method == LEARNER else run_root / method / scenario


def _learner(method: str, scenario: str, episodes: int, seeds: Sequence[int],
             run_root: Path, progress: bool) -> dict[str, Any]:
    if method == GENERALIST:
        config, run_dir, path = generalist_config(), run_root / GENERALIST, GENERALIST_CONFIG
    else:
        config = learner_config(scenario, method)
        run_dir, path = learner_run_dir(run_root, method, scenario), LEARNER_CONFIGS[method]
    return _train_and_evaluate(config, path, run_dir, scenario, episodes, seeds, progress)


def _train_and_evaluate(config: Config, config_path: Path, run_dir: Path, scenario: str,
                        episodes: int, seeds: Sequence[int], progress: bool
                        ) -> dict[str, Any]:
    """Train `config`'s `seeds` into `run_dir` (a finished run trains nothing), then
    every seed's best policy plays `scenario` at its swarm size."""
    from uavdef_jax.training.runner import run_training

    start = time.perf_counter()
    run_training(config, run_dir, resume=run_dir.exists(), progress=progress,
                 seeds=list(seeds))
    train_seconds = time.perf_counter() - start
    size = SCENARIOS[scenario].num_uavs
    result = evaluate_sweep(run_dir, [size], episodes, seed=EVALUATION_SEED, checkpoint=BEST,
                            baselines=[], scenario=scenario)
    evaluated = result["sizes"][str(size)]
    rows = {str(s): MetricsLog(path / METRICS_FILE).rows()
            for s, path in seed_dirs(run_dir).items()}
    curves = {s: greedy_curve(seed_rows) for s, seed_rows in rows.items()}
    return {
        "kind": "learner", "episodes": episodes, "seeds": list(seeds),
        "config": config_path.relative_to(CONFIGS_DIR.parent).as_posix(),
        "run_dir": str(run_dir),
        "train_seconds_this_call": train_seconds,
        # the last row's wall clock counts every call that trained the run
        "train_wall_seconds": max(float(r[-1]["wall_time_s"]) if r else 0.0
                                  for r in rows.values()),
        "still_improving": {s: still_improving(c, config.train.greedy_eval_episodes)
                            for s, c in curves.items()},
        "greedy_curves": curves,
        "summary": evaluated["pooled"],
        "per_seed": evaluated["seeds"],
        "mean_success": evaluated["mean_success"],
        "seed_min": evaluated["seed_min"], "seed_max": evaluated["seed_max"],
    }


def settings_of(method: str, scenario: str, args: argparse.Namespace) -> dict[str, Any]:
    """What a method's kept result must have been computed with to be reused."""
    if method == PLANNER:
        return {"episodes": args.planner_episodes}
    if method in LEARNERS:
        train = (generalist_config() if method == GENERALIST
                 else learner_config(scenario, method)).train
        return {"episodes": args.episodes, "seeds": list(args.seeds),
                "budget": {"total_env_steps": train.total_env_steps,
                           "num_envs": train.num_envs}}
    return {"episodes": args.episodes}


def run_method(method: str, scenario: str, args: argparse.Namespace) -> dict[str, Any]:
    """One method's result on one scenario (timed)."""
    start = time.perf_counter()
    if method in HEURISTICS:
        result = _heuristic(method, scenario, args.episodes)
    elif method == PLANNER:
        result = _planner(scenario, args.planner_episodes)
    else:
        result = _learner(method, scenario, args.episodes, args.seeds, args.run_root,
                          args.progress)
    result["seconds_this_call"] = time.perf_counter() - start
    return result


def _success(result: dict[str, Any] | None) -> float | None:
    return None if result is None else result["summary"]["success_rate"]


def scores_matrix(board: dict[str, Any], method: str, scenarios: Sequence[str]):
    """`[runs, scenarios]` success rates of `method` (runs: a learner's seeds, else the
    one evaluation), or None unless it has a result on every scenario."""
    results = [board["scenarios"].get(s, {}).get(method) for s in scenarios]
    if not scenarios or any(r is None for r in results):
        return None
    if method in LEARNERS:
        seeds = sorted(set.intersection(*(set(r["per_seed"]) for r in results)))
        return [[r["per_seed"][seed]["success_rate"] for r in results] for seed in seeds]
    return [[_success(r) for r in results]]


def finished_scenarios(board: dict[str, Any], method: str) -> list[str]:
    """The scenarios (in ladder order) where `method` has a result."""
    return [s for s in SCENARIOS if method in board["scenarios"].get(s, {})]


def summarize_methods(board: dict[str, Any], methods: Sequence[str],
                      scenarios: Sequence[str]) -> dict[str, Any]:
    """Aggregates (`evaluation.protocol`) of `methods` over `scenarios`, and each learner's
    probability of improvement over intercept, the planner and (a PPO learner) the
    default learner."""
    out: dict[str, Any] = {"scenarios_aggregated": list(scenarios), "aggregates": {},
                           "probability_of_improvement": {}}
    matrices = {m: scores_matrix(board, m, scenarios) for m in methods}
    for method, scores in matrices.items():
        if scores is not None:
            out["aggregates"][method] = {"runs": len(scores), **aggregate(scores)}
    for method in (m for m in methods if m in LEARNERS and matrices[m] is not None):
        others = ("intercept", PLANNER) + ((LEARNER,) if method != LEARNER else ())
        for other in (o for o in others if matrices.get(o) is not None):
            point, low, high = probability_of_improvement_ci(matrices[method],
                                                             matrices[other])
            out["probability_of_improvement"][f"{method} > {other}"] = {
                "point": point, "low": low, "high": high}
    return out


def summarize_board(board: dict[str, Any]) -> dict[str, Any]:
    """Aggregates over the scenarios that every complete method (one with results on the
    most scenarios) has finished; and, for each method on fewer (a learner still training
    the ladder scenario by scenario), the same over the scenarios it has finished, beside
    the complete methods on those scenarios."""
    finished = {m: done for m in METHODS if (done := finished_scenarios(board, m))}
    most = max((len(done) for done in finished.values()), default=0)
    complete = [m for m, done in finished.items() if len(done) == most]
    common = [s for s in SCENARIOS if all(s in finished[m] for m in complete)]
    out = summarize_methods(board, complete, common)
    out["partial"] = {
        method: summarize_methods(board, [*complete, method],
                                  [s for s in done if s in common])
        for method, done in finished.items() if method not in complete}
    return out


def _cell(result: dict[str, Any] | None) -> str:
    if result is None:
        return "not run"
    summary = result["summary"]
    low, high = summary["success_ci95"]
    text = f"{summary['success_rate']:.1%} [{low:.1%}, {high:.1%}]"
    if result["kind"] == "learner":
        text += f" (seeds {result['seed_min']:.1%}-{result['seed_max']:.1%})"
    return text


def _gap(a: float | None, b: float | None) -> str:
    return "-" if a is None or b is None else f"{100 * (a - b):+.1f}"


def format_board(board: dict[str, Any]) -> str:
    """The Markdown leaderboard of `board` (the JSON that `main` writes)."""
    lines = [
        "# Leaderboard",
        "",
        "Written by `python -m uavdef_jax.experiments.leaderboard` (`make leaderboard`); do "
        "not edit by hand. The protocol is `docs/protocol.md`; the scenarios "
        "`docs/scenarios.md`. Every method plays the episodes of evaluation seed "
        f"{EVALUATION_SEED}: the heuristics and each learner's seeds {board['episodes']} "
        f"of them, the planner the first {board['planner_episodes']}. Success with its 95% "
        "Wilson interval (a learner's pooled over its seeds, with the range of its "
        "seeds). The learners (the default DDPG/TD3 learner, IPPO and MAPPO) train on the "
        "same budget per scenario (the last table); the generalist (configs/generalist.yaml) "
        "is the default learner trained once on episodes drawn from the ladder's scenarios "
        "(all but sparse-kill-30uav-v1, whose observation differs) and plays each at its "
        "swarm size, beside the specialist trained on it alone. **The planner is "
        "privileged**: it reads "
        "the true state and plans with the env's own step, so it estimates what a scenario "
        "allows (a lower bound of its ceiling); it is no learner and teaches none.",
        "",
        "| scenario | random | pursuit | intercept | planner (privileged) | "
        + " | ".join(LEARNER_LABELS[m] for m in LEARNERS)
        + " | best learner - best heuristic (points) | best learner - planner (points) "
          "| generalist - specialist (points) |",
        "|---|" + "---|" * (len(METHODS) + 3),
    ]
    for name in SCENARIOS:
        row = board["scenarios"].get(name)
        if row is None:
            continue
        best = max((s for s in (_success(row.get(h)) for h in HEURISTICS) if s is not None),
                   default=None)
        learned = max((row[m]["mean_success"] for m in LEARNER_CONFIGS if m in row),
                      default=None)
        generalist, specialist = (row[m]["mean_success"] if m in row else None
                                  for m in (GENERALIST, LEARNER))
        lines.append(f"| `{name}` | " + " | ".join(_cell(row.get(m)) for m in METHODS)
                     + f" | {_gap(learned, best)} | {_gap(learned, _success(row.get(PLANNER)))}"
                     f" | {_gap(generalist, specialist)} |")
    lines += _guidance_lines(board) + _aggregate_lines(board) + _budget_lines(board)
    return "\n".join(lines) + "\n"


def _guidance_lines(board: dict[str, Any]) -> list[str]:
    lines = ["", "## By the enemy's guidance law", "",
             "| scenario | law | " + " | ".join(METHODS) + " |",
             "|---|---|" + "---|" * len(METHODS)]
    for name in SCENARIOS:
        row = board["scenarios"].get(name)
        for law in GUIDANCE_NAMES if row else ():
            cells = [f"{r['summary']['per_guidance'][law]['success_rate']:.1%}"
                     if (r := row.get(m)) else "-" for m in METHODS]
            lines.append(f"| `{name}` | {law} | " + " | ".join(cells) + " |")
    return lines


def _aggregate_lines(board: dict[str, Any]) -> list[str]:
    summary = board.get("summary", {})
    lines = ["", "## Across scenarios", "",
             f"Over the scenarios where every method with results on the most scenarios has "
             f"one ({summary.get('scenarios_aggregated', [])}); 95% stratified bootstrap "
             "intervals (`uavdef_jax.evaluation.protocol`). A method's runs are a learner's "
             "seeds, or the one evaluation of a deterministic method."]
    lines += _summary_lines(summary)
    for method, partial in summary.get("partial", {}).items():
        scenarios = partial["scenarios_aggregated"]
        lines += ["", f"### {LEARNER_LABELS.get(method, method)} on the {len(scenarios)} "
                      f"scenarios it has finished so far", "",
                  f"Beside the other methods on the same scenarios ({scenarios})."]
        lines += _summary_lines(partial)
    return lines


def _summary_lines(summary: dict[str, Any]) -> list[str]:
    """The table of a `summarize_methods` result and its probabilities of improvement."""
    lines = ["", "| method | mean | IQM | optimality gap |", "|---|---|---|---|"]
    for method, stats in summary.get("aggregates", {}).items():
        cells = [_aggregate_cell(stats[k], stats["runs"])
                 for k in ("mean", "iqm", "optimality_gap")]
        lines.append(f"| {LEARNER_LABELS.get(method, method)} | " + " | ".join(cells) + " |")
    for pair, value in summary.get("probability_of_improvement", {}).items():
        lines.append(f"\nP({pair}) = {value['point']:.2f} [{value['low']:.2f}, "
                     f"{value['high']:.2f}]")
    return lines


def method_seconds(result: dict[str, Any]) -> float:
    """A method's compute on one scenario, in seconds: its last call's, and for the
    learner its training's wall time over every call (metrics.csv) plus its evaluation."""
    if result["kind"] != "learner":
        return result["seconds_this_call"]
    evaluation = result["seconds_this_call"] - result["train_seconds_this_call"]
    return result["train_wall_seconds"] + evaluation


def _aggregate_cell(value: dict[str, float], runs: int) -> str:
    """`point [low, high]`; one run has no interval over runs (its episodes' noise is in
    the per-scenario Wilson intervals)."""
    if runs < 2:
        return f"{value['point']:.1%} (1 run)"
    return f"{value['point']:.1%} [{value['low']:.1%}, {value['high']:.1%}]"


def _budget_lines(board: dict[str, Any]) -> list[str]:
    lines = ["", "## Compute and budgets", "",
             "| scenario | method | seconds | budget | still improving at the end |",
             "|---|---|---|---|---|"]
    total = 0.0
    generalist_trained = False  # the generalist trains once; its later rows only evaluate
    for name in SCENARIOS:
        for method, result in board["scenarios"].get(name, {}).items():
            seconds = method_seconds(result)
            if method == GENERALIST:
                if generalist_trained:
                    seconds = result["seconds_this_call"] - result["train_seconds_this_call"]
                generalist_trained = True
            total += seconds
            budget = improving = "-"
            if method == PLANNER:
                compute = result["compute"]
                budget = (f"{compute['env_steps_per_decision']:,.0f} env steps and "
                          f"{1e3 * compute['seconds_per_decision']:.1f} ms per decision")
            if method in LEARNERS:
                b = result["budget"]
                budget = f"{b['total_env_steps']:,} env steps, {b['num_envs']} env slots"
                improving = ", ".join(f"seed {s}: {v['improving']}"
                                      for s, v in result["still_improving"].items())
            lines.append(f"| `{name}` | {method} | {seconds:.0f} | {budget} | {improving} |")
    lines.append(f"\nTotal: {total / 3600:.2f} hours on this machine ({board['machine']}).")
    return lines


def plot_board(board: dict[str, Any], path: Path) -> None:
    """Each method's success (95% interval; a learner: its seeds' range) per scenario,
    the scenarios from the easiest to the hardest for the intercept heuristic."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [(name, board["scenarios"][name]) for name in SCENARIOS if name in board["scenarios"]]
    rows.sort(key=lambda item: -(_success(item[1].get("intercept")) or 0.0))
    figure, axes = plt.subplots(figsize=(max(6.0, 1.1 * len(rows) + 2), 4.5))
    for offset, method in enumerate(METHODS):
        xs, ys, low, high = [], [], [], []
        for x, (_, row) in enumerate(rows):
            result = row.get(method)
            if result is None:
                continue
            y = result.get("mean_success", _success(result))
            lo, hi = ((result["seed_min"], result["seed_max"]) if method in LEARNERS
                      else result["summary"]["success_ci95"])
            xs.append(x + (offset - (len(METHODS) - 1) / 2) * 0.1)
            ys.append(y)
            low.append(max(y - lo, 0.0))
            high.append(max(hi - y, 0.0))
        label = (f"{method} (privileged)" if method == PLANNER
                 else LEARNER_LABELS.get(method, method))
        axes.errorbar(xs, ys, yerr=[low, high], fmt="o", capsize=3, label=label)
    axes.set_xticks(range(len(rows)), [name for name, _ in rows], rotation=30, ha="right")
    axes.set_ylabel("success rate")
    axes.set_ylim(0.0, 1.02)
    axes.grid(axis="y", alpha=0.3)
    axes.legend(fontsize=8, loc="lower left")
    axes.set_title("uavdef_jax leaderboard: scenarios from the easiest to the hardest for "
                   "intercept\nbars: 95% Wilson intervals; a learner's: the range of its seeds",
                   fontsize=10)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(path, dpi=120)
    plt.close(figure)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), metavar="NAME",
                        help=f"scenarios, of {list(SCENARIOS)} (default: all)")
    parser.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2],
                        help="each learner's training seeds (default: 0 1 2)")
    parser.add_argument("--episodes", type=positive_int, default=10000)
    parser.add_argument("--planner-episodes", type=positive_int, default=1000)
    parser.add_argument("--run-root", type=Path, default=Path("runs/leaderboard"))
    parser.add_argument("--out", type=Path, default=Path("docs/leaderboard.md"))
    parser.add_argument("--json", type=Path, default=Path("docs/leaderboard.json"))
    parser.add_argument("--figure", type=Path, default=Path("docs/figures/leaderboard.png"))
    parser.add_argument("--no-progress", dest="progress", action="store_false")
    return parser.parse_args(argv)


def _check(args: argparse.Namespace) -> None:
    unknown = [s for s in args.scenarios if s not in SCENARIOS]
    if unknown:
        raise ValueError(f"unknown scenario(s) {unknown}: choose from {list(SCENARIOS)}")
    check_seeds(args.seeds)
    for path, flag in ((args.out, "--out"), (args.json, "--json"), (args.figure, "--figure")):
        check_output_file(path, flag)


def load_board(path: Path, args: argparse.Namespace) -> dict[str, Any]:
    """The leaderboard JSON written by an earlier call, or an empty one."""
    board = json.loads(path.read_text()) if path.exists() else {"scenarios": {}}
    board.update(episodes=args.episodes, planner_episodes=args.planner_episodes,
                 evaluation_seed=EVALUATION_SEED, machine=board.get("machine") or machine())
    return board


def machine() -> str:
    """``<CPU model>, <N> cores`` of this machine."""
    return f"{cpu_model()}, {os.cpu_count()} cores"


def update_board(board: dict[str, Any], args: argparse.Namespace,
                 save: Callable[[dict[str, Any]], None]) -> None:
    """Run every method not yet in `board` (or run with other settings), saving after each."""
    for scenario in (s for s in SCENARIOS if s in args.scenarios):
        row = board["scenarios"].setdefault(scenario, {})
        for method in (m for m in METHODS if m in args.methods):
            if method == GENERALIST and scenario not in generalist_scenarios(
                    generalist_config()):
                continue  # not one of its scenarios (another observation, docs/scenarios.md)
            wanted = settings_of(method, scenario, args)
            done = row.get(method)
            if done is not None and all(done.get(k) == v for k, v in wanted.items()):
                continue
            print(f"{scenario}: {method} ...", flush=True)
            row[method] = {**run_method(method, scenario, args), **wanted}
            board["summary"] = summarize_board(board)
            save(board)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on bad input."""
    args = parse_args(argv)
    try:
        _check(args)
        board = load_board(args.json, args)

        def save(current: dict[str, Any]) -> None:
            write_json(args.json, current)
            write_text_atomically(args.out, format_board(current))

        update_board(board, args, save)
        board["summary"] = summarize_board(board)
        save(board)
        plot_board(board, args.figure)
    except (ConfigError, CheckpointError, RunDirError, DeviceError, ValueError,
            OSError) as error:
        return cli.report_error(COMMAND, error)
    print(format_board(board))
    print(f"wrote {args.out}, {args.json}, {args.figure}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
