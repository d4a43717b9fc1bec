"""Train the UAV swarm with DDPG: `python train.py --num-envs 4096`.

Loads a YAML config (default `configs/default.yaml`), applies the command-line
overrides, trains into `--run-dir` (metrics.csv, checkpoints, the resolved
config) and prints a summary. `--resume` continues an interrupted run.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

DEFAULT_CONFIG = Path(__file__).parent / "configs" / "default.yaml"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                        help="YAML config (default: configs/default.yaml)")
    parser.add_argument("--num-envs", type=int, help="episodes simulated in parallel")
    parser.add_argument("--total-env-steps", type=int, help="env steps over all env slots")
    seeds = parser.add_mutually_exclusive_group()
    seeds.add_argument("--seed", type=int, help="PRNG seed")
    seeds.add_argument("--seeds", type=int, nargs="+", metavar="SEED",
                       help="train these seeds at once in one vmapped program; each writes "
                            "a complete run to <run-dir>/seed_<seed>")
    parser.add_argument("--run-dir", type=Path,
                        help="output dir (default: runs/<config name>-seed<seed>, or "
                             "runs/<config name>-seeds with --seeds)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --run-dir from its latest checkpoint")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="override a config value, e.g. --set agent.gamma=0.95 (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from uavdef_jax.config import ConfigError, LearningBudgetWarning, load_config
    from uavdef_jax.training.checkpoint import CheckpointError
    from uavdef_jax.training.runner import RunDirError, run_training

    overrides = list(args.overrides)
    for flag, key in (("num_envs", "train.num_envs"), ("total_env_steps", "train.total_env_steps"),
                      ("seed", "train.seed")):
        if getattr(args, flag) is not None:
            overrides.append(f"{key}={getattr(args, flag)}")
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", LearningBudgetWarning)
            config = load_config(args.config, overrides)
        for warning in caught:
            if issubclass(warning.category, LearningBudgetWarning):
                print(f"train.py: warning: {warning.message}", file=sys.stderr)
            else:
                warnings.showwarning(warning.message, warning.category, warning.filename,
                                     warning.lineno)
        default_name = (f"{args.config.stem}-seeds" if args.seeds else
                        f"{args.config.stem}-seed{config.train.seed}")
        run_dir = args.run_dir or Path("runs") / default_name
        result = run_training(config, run_dir, resume=args.resume, progress=not args.no_progress,
                              seeds=args.seeds)
    except (ConfigError, CheckpointError, RunDirError) as error:
        print(f"train.py: error: {error}", file=sys.stderr)
        return 2
    rows = result.seed_rows or ([result.last_row] if result.last_row else [])
    for seed, row in zip(args.seeds or [config.train.seed], rows, strict=False):
        print(f"seed {seed}: trained {row['env_steps']} env steps ({row['agent_steps']} agent "
              f"steps, {row['updates']} updates, {row['episodes']} episodes) in "
              f"{row['wall_time_s']:.0f} s; last chunk: success {row['success_rate']:.3f} "
              f"(with exploration noise), greedy {row['greedy_success_rate']:.3f}, return "
              f"{row['return_mean']:.1f}")
    if not rows:
        print("the run was already complete; nothing to train")
    print(f"run dir: {result.run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
