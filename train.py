"""Train the UAV swarm with DDPG: `python train.py --num-envs 4096`.

Loads a YAML config (default `configs/default.yaml`), applies the command-line
overrides, trains into `--run-dir` (metrics.csv, checkpoints, the resolved
config) and prints a summary. `--resume` continues an interrupted run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

DEFAULT_CONFIG = Path(__file__).parent / "configs" / "default.yaml"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                        help="YAML config (default: configs/default.yaml)")
    parser.add_argument("--num-envs", type=int, help="episodes simulated in parallel")
    parser.add_argument("--total-env-steps", type=int, help="env steps over all env slots")
    parser.add_argument("--seed", type=int, help="PRNG seed")
    parser.add_argument("--run-dir", type=Path,
                        help="output dir (default: runs/<config name>-seed<seed>)")
    parser.add_argument("--resume", action="store_true",
                        help="continue the run in --run-dir from its latest checkpoint")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE",
                        help="override a config value, e.g. --set agent.gamma=0.95 (repeatable)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    from uavdef_jax.config import ConfigError, load_config
    from uavdef_jax.training.checkpoint import CheckpointError
    from uavdef_jax.training.runner import RunDirError, run_training

    overrides = list(args.overrides)
    for flag, key in (("num_envs", "train.num_envs"), ("total_env_steps", "train.total_env_steps"),
                      ("seed", "train.seed")):
        if getattr(args, flag) is not None:
            overrides.append(f"{key}={getattr(args, flag)}")
    try:
        config = load_config(args.config, overrides)
        run_dir = args.run_dir or Path("runs") / f"{args.config.stem}-seed{config.train.seed}"
        result = run_training(config, run_dir, resume=args.resume, progress=not args.no_progress)
    except (ConfigError, CheckpointError, RunDirError) as error:
        print(f"train.py: error: {error}", file=sys.stderr)
        return 2
    row = result.last_row
    if row:
        print(f"trained {row['env_steps']} env steps ({row['agent_steps']} agent steps, "
              f"{row['updates']} updates, {row['episodes']} episodes) in "
              f"{row['wall_time_s']:.0f} s; last chunk: success {row['success_rate']:.3f} "
              f"(with exploration noise), return {row['return_mean']:.1f}")
    else:
        print("the run was already complete; nothing to train")
    print(f"run dir: {result.run_dir}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
