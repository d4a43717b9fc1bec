"""A sweep file trained as one `train.py --sweep` against its variants run one after another.

    python -m benchmarks.ablations [--sweep configs/sweeps/ablations.yaml] [--seeds 0 1]
                                   [--set train.total_env_steps=...]

The sweep trains its groups (variants that differ only in traced values share one
vmapped program; docs in `uavdef_jax.experiments.sweep`) in one process. One after
another: each variant's resolved config trains in its own `train.py --config ...
--seeds ...` process, as a user without sweeps would run the study. Both train
the same members on the same (short, by default) budget from a fresh run dir;
the times are wall-clock seconds of the processes (start-up and compiling
included), less the sweep's summary evaluation (timed apart, since the
one-after-another runs have none).
Writes `benchmarks/results/ablations.json` and a section of `BENCHMARKS.md`.
"""

from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import yaml

from benchmarks.env import machine_line, run_benchmark
from uavdef_jax.config import LearningBudgetWarning, config_to_dict
from uavdef_jax.experiments.sweep import GROUP_LINE, SUMMARY_LINE, load_sweep

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_SWEEP = ROOT / "configs" / "sweeps" / "ablations.yaml"
MARKERS = ("<!-- ablations-benchmark:start -->", "<!-- ablations-benchmark:end -->")
# A budget short enough for both ways to finish in about half an hour on 2 cores: 160
# iterations of 1024 envs, the first 60 warm-up, 16 updates in each of the others.
SHORT_BUDGET = ("train.num_envs=1024", "train.total_env_steps=163840",
                "train.warmup_env_steps=61440", "train.num_chunks=2",
                "train.checkpoint_every_chunks=2", "train.greedy_eval_episodes=1024")


def parse_args(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ablations",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--sweep", type=Path, default=DEFAULT_SWEEP)
    parser.add_argument("--seeds", type=int, nargs="+", help="replace the sweep file's seeds")
    parser.add_argument("--set", dest="overrides", nargs="+", default=list(SHORT_BUDGET),
                        metavar="SECTION.KEY=VALUE",
                        help="overrides of every variant (default: a short budget, %(default)s)")
    parser.add_argument("--work-dir", type=Path, default=Path("runs/bench-ablations"),
                        help="where both ways train (must be empty or absent)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/ablations.json"))
    parser.add_argument("--markdown", type=Path, default=Path("BENCHMARKS.md"))
    return parser.parse_args(argv)


def _run(command: list[str]) -> tuple[str, float]:
    """Run a `train.py` command to completion; its stdout and wall-clock seconds."""
    print("$", shlex.join(command), flush=True)
    begin = time.perf_counter()
    done = subprocess.run(command, cwd=ROOT, capture_output=True, text=True)
    seconds = time.perf_counter() - begin
    if done.returncode != 0:
        raise RuntimeError(f"{shlex.join(command)} failed ({done.returncode}):\n{done.stderr}")
    return done.stdout, seconds


def _sets(overrides: list[str]) -> list[str]:
    return [word for override in overrides for word in ("--set", override)]


def _train_py(*arguments: str) -> list[str]:
    return [sys.executable, str(ROOT / "train.py"), "--no-progress", *arguments]


def as_one_sweep(args: argparse.Namespace, seeds: list[int]) -> dict[str, Any]:
    """`train.py --sweep`: its wall less its summary, its groups' seconds (as it reports them)."""
    stdout, wall = _run(_train_py("--sweep", str(args.sweep), "--run-dir",
                                  str(args.work_dir / "sweep"), "--seeds", *map(str, seeds),
                                  *_sets(args.overrides)))
    groups = [{"group": int(g), "members": int(m), "seconds": float(s)}
              for g, m, s in GROUP_LINE.findall(stdout)]
    summary = float(SUMMARY_LINE.search(stdout).group(1))
    return {"groups": groups, "training_s": wall - summary, "wall_s": wall, "summary_s": summary}


def one_after_another(args: argparse.Namespace, sweep, seeds: list[int]) -> list[dict]:
    """Each variant's resolved config in its own `train.py --config ... --seeds` process."""
    configs = args.work_dir / "configs"
    configs.mkdir(parents=True)
    rows = []
    for variant in sweep.variants:
        path = configs / f"{variant.name}.yaml"
        path.write_text(yaml.safe_dump(config_to_dict(variant.config), sort_keys=False))
        _, wall = _run(_train_py("--config", str(path), "--seeds", *map(str, seeds),
                                 "--run-dir", str(args.work_dir / "one-by-one" / variant.name)))
        rows.append({"variant": variant.name, "wall_s": wall})
        print(f"{variant.name}: {wall:.0f} s", flush=True)
    return rows


def measure(args: argparse.Namespace) -> dict[str, Any]:
    with warnings.catch_warnings():  # the budget's warnings: train.py prints them
        warnings.simplefilter("ignore", LearningBudgetWarning)
        sweep = load_sweep(args.sweep, args.overrides, seeds=args.seeds)
    seeds = list(sweep.seeds)
    if args.work_dir.exists() and any(args.work_dir.iterdir()):
        raise SystemExit(f"--work-dir {str(args.work_dir)!r} already holds files; remove it "
                         f"or choose another (nothing was deleted)")
    together = as_one_sweep(args, seeds)
    apart = one_after_another(args, sweep, seeds)
    apart_s = sum(row["wall_s"] for row in apart)
    print(f"one sweep: {together['training_s']:.0f} s of training in "
          f"{len(together['groups'])} groups; one after another: {apart_s:.0f} s in "
          f"{len(apart)} runs", flush=True)
    return {"config": {"sweep": str(args.sweep), "overrides": args.overrides, "seeds": seeds,
                       "variants": len(sweep.variants), "eval_episodes": sweep.eval_episodes,
                       "groups": len(together["groups"])},
            "one_sweep": together, "one_after_another": apart,
            "one_after_another_s": apart_s,
            "speedup": apart_s / together["training_s"]}


def markdown_section(report: dict[str, Any], command: str) -> str:
    config, together = report["config"], report["one_sweep"]
    apart_s = report["one_after_another_s"]
    lines = [
        MARKERS[0],
        "## The ablation study as one sweep",
        "",
        machine_line(report["machine"], command),
        "",
        f"`{Path(config['sweep']).name}`: {config['variants']} variants x seeds "
        f"{config['seeds']}, with `--set {' '.join(config['overrides'])}` on every variant. "
        f"One sweep: `train.py --sweep`, {config['groups']} compiled groups in one "
        f"process. One after another: each variant's config in its own `train.py --seeds` "
        f"process. Wall-clock seconds of the processes (start-up and compiling included), "
        f"less the sweep's summary evaluation.",
        "",
        "| way | programs | training, s | speed-up |",
        "|---|---:|---:|---:|",
        f"| one after another | {config['variants']} | {apart_s:.0f} | 1.00x |",
        f"| one sweep | {config['groups']} | {together['training_s']:.0f} | "
        f"{report['speedup']:.2f}x |",
        "",
        f"The sweep's summary (each variant's best policies on {config['eval_episodes']} "
        f"episodes per seed) took {together['summary_s']:.0f} s more. Per variant and per "
        f"group: "
        "`benchmarks/results/ablations.json`.",
        MARKERS[1],
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    return run_benchmark("benchmarks.ablations", argv, parse_args, measure, markdown_section,
                         MARKERS)


if __name__ == "__main__":
    sys.exit(main())
