"""Learners side by side: greedy success against env steps and wall-clock time, and when each
reached 95% and 99%.

    python -m uavdef_jax.experiments.learners --run DDPG=runs/ddpg --run IPPO=runs/ippo \\
        --run MAPPO=runs/mappo [--out docs/figures]

Each `--run NAME=DIR` names a learner and its runs: a run dir (its `metrics.csv`) or a
multi-seed dir (`seed_<s>/metrics.csv` each), trained on the same task with greedy
evaluations logged. Writes `learners.png` (`plot_learner_comparison`) and `learners.md`
(`learner_table`) into `--out` (default `docs/figures`), replacing files of those names.
On a bad input it prints one line `uavdef-learners: error: ...` and exits
with code 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from uavdef_jax import cli
from uavdef_jax.evaluation.outputs import check_output_dir
from uavdef_jax.files import write_text_atomically
from uavdef_jax.rundir import METRICS_FILE, RunDirError, seed_dirs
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


def load_learner_metrics(run_dir: Path) -> MetricsBySeed:
    """The metrics of a run dir ({its seed: columns}) or of a multi-seed dir (by seed).

    Raises RunDirError if it is neither, ValueError if a file is unreadable or lacks
    one of `NEEDED_COLUMNS`."""
    single = run_dir / METRICS_FILE
    paths = {0: single} if single.is_file() else {
        seed: seed_dir / METRICS_FILE for seed, seed_dir in seed_dirs(run_dir).items()}
    by_seed = {seed: load_metrics(path) for seed, path in paths.items()}
    for seed, metrics in by_seed.items():
        missing = [name for name in NEEDED_COLUMNS if name not in metrics]
        if missing:
            raise ValueError(f"the metrics of {str(run_dir)!r} (seed {seed}) lack the "
                             f"column(s) {missing}")
    return by_seed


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


def learner_table(runs: Mapping[str, MetricsBySeed]) -> str:
    """Markdown: per learner its seeds, the last and best greedy success (means over
    seeds), env steps and seconds to 95% and 99% (means over the seeds that reached
    them), and the training's wall-clock microseconds per env step (its whole run:
    compiling and the greedy evaluations included)."""
    lines = ["| learner | seeds | last greedy | best greedy | env steps to 95% | time to 95% "
             "| env steps to 99% | time to 99% | µs per env step |",
             "|---|---|---|---|---|---|---|---|---|"]
    for name, by_seed in runs.items():
        last = np.mean([_last_greedy(m) for m in by_seed.values()])
        best = np.mean([np.nanmax(m[GREEDY_COLUMN]) for m in by_seed.values()])
        cost = np.mean([m[WALL_TIME][-1] / m[ENV_STEPS][-1] * 1e6 for m in by_seed.values()])
        lines.append(f"| {name} | {len(by_seed)} | {last:.3f} | {best:.3f} | "
                     + " | ".join(_reached(by_seed, t) for t in THRESHOLDS)
                     + f" | {cost:.0f} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad input."""
    args = parse_args(argv)
    names = [name for name, _ in args.run]
    if len(set(names)) < len(names):
        return cli.report_error(COMMAND, f"--run names must differ, got {names}")
    try:
        runs = {name: load_learner_metrics(directory) for name, directory in args.run}
        check_output_dir(args.out, "learners")
        args.out.mkdir(parents=True, exist_ok=True)
        figure = save_figure(plot_learner_comparison(runs), args.out / "learners.png")
        table = args.out / "learners.md"
        write_text_atomically(table, learner_table(runs))
    except (ValueError, RunDirError, OSError) as error:
        return cli.report_error(COMMAND, error)
    print(f"wrote {figure}, {table}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
