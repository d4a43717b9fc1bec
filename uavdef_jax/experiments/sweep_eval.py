"""Evaluate every seed of a multi-seed run at several swarm sizes, with spread and intervals.

    python -m uavdef_jax.experiments.sweep_eval --run-dir runs/default-seeds \
        --num-uavs 5 10 20 30 50 --episodes 10000 [--checkpoint best] [--seed 0] \
        [--baselines intercept pursuit random]

`--run-dir` holds the `seed_<s>/` runs that `train.py --seeds ...` writes. Each
seed's greedy policy plays the same `--episodes` episodes at every swarm size
(zero-shot for sizes it was not trained with); the baselines play them once.
Writes `<run-dir>/sweep_eval.json` and prints a Markdown table. Sizes evaluated
by an earlier call (with the same seeds, checkpoint and evaluation seed) stay in
the file, so sizes can be evaluated with different numbers of episodes. On bad
input it prints one line `uavdef-sweep-eval: error: ...` and exits with 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavdef_jax import cli
from uavdef_jax.baselines import POLICIES
from uavdef_jax.config import ConfigError
from uavdef_jax.devices import DeviceError, start_devices
from uavdef_jax.evaluation.report import positive_int
from uavdef_jax.evaluation.sweep_eval import LATEST, evaluate_sweep, format_table
from uavdef_jax.rundir import SWEEP_EVAL_FILE, RunDirError
from uavdef_jax.scenarios import SCENARIOS
from uavdef_jax.training.checkpoint import BEST, CheckpointError

COMMAND = "uavdef_jax.experiments.sweep_eval"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--run-dir", type=Path, required=True,
                        help="dir of seed_<s>/ runs (train.py --seeds)")
    parser.add_argument("--num-uavs", type=positive_int, nargs="+", default=None,
                        help="swarm sizes to evaluate at, each 1..64 (default: the "
                             "scenario's, or the trained one)")
    parser.add_argument("--scenario", default=None, metavar="NAME",
                        help=f"evaluate in a registered scenario, of {list(SCENARIOS)} "
                             f"(default: the env the seeds were trained in)")
    parser.add_argument("--episodes", type=positive_int, default=10000,
                        help="episodes per policy and size (default: 10000)")
    parser.add_argument("--checkpoint", choices=[BEST, LATEST], default=BEST,
                        help="each seed's best greedy policy (default) or its latest checkpoint")
    parser.add_argument("--baselines", nargs="*", choices=sorted(POLICIES), default=None,
                        metavar="NAME", help="baselines to compare with (default: all)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed of the episodes")
    parser.add_argument("--devices", type=positive_int, default=1, metavar="N",
                        help="split the episodes over N devices (on a CPU, one per core; "
                             "the same results)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on bad input."""
    args = parse_args(argv)
    try:
        start_devices()
        result = evaluate_sweep(args.run_dir, args.num_uavs, args.episodes, seed=args.seed,
                                checkpoint=args.checkpoint, baselines=args.baselines,
                                num_devices=args.devices, scenario=args.scenario)
    except (ConfigError, CheckpointError, RunDirError, DeviceError, ValueError,
            OSError) as error:
        return cli.report_error(COMMAND, error)
    print(format_table(result))
    print(f"wrote {Path(args.run_dir) / SWEEP_EVAL_FILE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
