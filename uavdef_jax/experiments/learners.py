"""Learners side by side: greedy success against env steps and wall-clock time, and when each
reached 95% and 99%.

    python -m uavdef_jax.experiments.learners --run DDPG=runs/ddpg --run IPPO=runs/ippo \\
        --run MAPPO=runs/mappo [--out docs/figures]

Each `--run NAME=DIR` names a learner and its runs: a run dir (its `metrics.csv`) or a
multi-seed dir (`seed_<s>/metrics.csv` each), trained on the same task with greedy
evaluations logged. Writes `learners.png` (`plot_learner_comparison`) and `learners.md`
(`learner_table`) into `--out` (default `docs/figures`), replacing files of those names.
Where every seed of a learner has an `eval.json` (`uavdef_jax.evaluate`, all on the
same swarm size and episode count; evaluate every learner on the same episodes), the
table also gives the IQM over seeds of those evaluations' success rates, with its 95%
stratified bootstrap interval. On a bad input it prints one line
`uavdef-learners: error: ...` and exits with code 2.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from uavdef_jax import cli
from uavdef_jax.evaluation.outputs import check_output_dir
from uavdef_jax.evaluation.protocol import interquartile_mean, stratified_bootstrap_ci
from uavdef_jax.files import write_text_atomically
from uavdef_jax.rundir import EVAL_FILE, METRICS_FILE, RunDirError, seed_dirs
from uavdef_jax.viz.curves import GREEDY_COLUMN, load_metrics, save_figure
from uavdef_jax.viz.results import (
    ENV_STEPS,
    WALL_TIME,
    MetricsBySeed,
    plot_learner_comparison,
    time_to_threshold,
)

COMMAND = "uavdef_jax.experiments.learners"
THRESHOLDS = (0.95, 0.99)
NEEDED_COLUMNS = (ENV_STEPS, WALL_TIME, GREEDY_COLUMN)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--run", action="append", required=True, metavar="NAME=DIR",
                        type=_named_run, help="a learner's name and its run dir or multi-seed "
                                              "dir (repeat for each learner)")
    parser.add_argument("--out", type=Path, default=Path("docs/figures"),
                        help="output dir (default: docs/figures)")
    return parser.parse_args(argv)


def _named_run(text: str) -> tuple[str, Path]:
    name, sep, directory = text.partition("=")
    if not sep or not name.strip() or not directory:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=DIR (e.g. IPPO=runs/ippo)")
    return name.strip(), Path(directory)


def learner_run_dirs(run_dir: Path) -> dict[int, Path]:
    """{seed: run dir}: {0: run_dir} for a run dir, its `seed_<s>` dirs for a multi-seed dir.

    Raises RunDirError if it is neither."""
    return {0: run_dir} if (run_dir / METRICS_FILE).is_file() else seed_dirs(run_dir)


def load_learner_metrics(run_dir: Path) -> MetricsBySeed:
    """The metrics of a run dir ({its seed: columns}) or of a multi-seed dir (by seed).

    Raises RunDirError if it is neither, ValueError if a file is unreadable or lacks
    one of `NEEDED_COLUMNS`."""
    by_seed = {seed: load_metrics(directory / METRICS_FILE)
               for seed, directory in learner_run_dirs(run_dir).items()}
    for seed, metrics in by_seed.items():
        missing = [name for name in NEEDED_COLUMNS if name not in metrics]
        if missing:
            raise ValueError(f"the metrics of {str(run_dir)!r} (seed {seed}) lack the "
                             f"column(s) {missing}")
    return by_seed


def load_learner_evaluations(run_dir: Path) -> dict[int, float] | None:
    """{seed: success rate of its `eval.json`}, or None unless every seed has one.

    Raises ValueError if an eval.json is unreadable or its evaluations differ in swarm
    size, scenario or episode count (their success rates would not be comparable)."""
    paths = {seed: directory / EVAL_FILE
             for seed, directory in learner_run_dirs(run_dir).items()}
    if not all(path.is_file() for path in paths.values()):
        return None
    rates, settings = {}, set()
    for seed, path in paths.items():
        try:
            report = json.loads(path.read_text())
            rates[seed] = float(report["learned"]["success_rate"])
            settings.add((report["num_uavs"], report.get("scenario"), report["episodes"]))
        except (OSError, ValueError, KeyError, TypeError) as error:
            raise ValueError(f"{str(path)!r} is not an evaluation's eval.json: {error!r}"
                             ) from error
    if len(settings) > 1:
        raise ValueError(f"the eval.json files of {str(run_dir)!r} evaluate different "
                         f"settings (num_uavs, scenario, episodes): {sorted(settings, key=str)}")
    return rates


def _last_greedy(metrics) -> float:
    greedy = np.asarray(metrics[GREEDY_COLUMN], np.float64)
    finite = greedy[np.isfinite(greedy)]
    return float(finite[-1]) if finite.size else float("nan")


def _reached(by_seed: MetricsBySeed, threshold: float) -> str:
    """Mean env steps and seconds to `threshold` over the seeds that reached it."""
    rows = [row for row in time_to_threshold(by_seed, threshold,
                                             ("chunk", ENV_STEPS, WALL_TIME)).values()
            if row["chunk"] is not None]
    if not rows:
        return "never | never"
    share = f" ({len(rows)}/{len(by_seed)})" if len(by_seed) > 1 else ""
    steps = np.mean([row[ENV_STEPS] for row in rows]) / 1e6
    seconds = np.mean([row[WALL_TIME] for row in rows])
    return f"{steps:.2f}M{share} | {seconds:.0f} s{share}"


def _evaluated(rates: Mapping[int, float] | None) -> str:
    """The IQM over seeds of their evaluations' success, with its bootstrap interval."""
    if rates is None:
        return "not evaluated"
    scores = np.array(list(rates.values()))[:, None]
    point, low, high = stratified_bootstrap_ci(scores, interquartile_mean)
    return f"{100 * point:.2f}% [{100 * low:.2f}, {100 * high:.2f}]"


def learner_table(runs: Mapping[str, MetricsBySeed],
                  evaluations: Mapping[str, Mapping[int, float] | None] | None = None) -> str:
    """Markdown: per learner its seeds, the last and best greedy success (means over
    seeds), env steps and seconds to 95% and 99% (means over the seeds that reached
    them), the training's wall-clock microseconds per env step (its whole run:
    compiling and the greedy evaluations included) and, from `evaluations` ({learner:
    {seed: success rate} or None}), the IQM over seeds of the evaluated success with its
    95% stratified bootstrap interval (`protocol.stratified_bootstrap_ci`; with one seed
    the interval is that one value)."""
    evaluations = evaluations or {}
    lines = ["| learner | seeds | last greedy | best greedy | env steps to 95% | time to 95% "
             "| env steps to 99% | time to 99% | µs per env step | evaluated, IQM over seeds |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, by_seed in runs.items():
        last = np.mean([_last_greedy(m) for m in by_seed.values()])
        best = np.mean([np.nanmax(m[GREEDY_COLUMN]) for m in by_seed.values()])
        cost = np.mean([m[WALL_TIME][-1] / m[ENV_STEPS][-1] * 1e6 for m in by_seed.values()])
        lines.append(f"| {name} | {len(by_seed)} | {last:.3f} | {best:.3f} | "
                     + " | ".join(_reached(by_seed, t) for t in THRESHOLDS)
                     + f" | {cost:.0f} | {_evaluated(evaluations.get(name))} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad input."""
    args = parse_args(argv)
    names = [name for name, _ in args.run]
    if len(set(names)) < len(names):
        return cli.report_error(COMMAND, f"--run names must differ, got {names}")
    try:
        runs = {name: load_learner_metrics(directory) for name, directory in args.run}
        evaluations = {name: load_learner_evaluations(directory)
                       for name, directory in args.run}
        check_output_dir(args.out, "learners")
        args.out.mkdir(parents=True, exist_ok=True)
        figure = save_figure(plot_learner_comparison(runs), args.out / "learners.png")
        table = args.out / "learners.md"
        write_text_atomically(table, learner_table(runs, evaluations))
    except (ValueError, RunDirError, OSError) as error:
        return cli.report_error(COMMAND, error)
    print(f"wrote {figure}, {table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
