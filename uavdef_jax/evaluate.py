"""Evaluate a trained policy: the greedy learned policy against the baselines, with figures.

    python -m uavdef_jax.evaluate --run-dir runs/paper-seed0 --num-uavs 30 --episodes 4096
        [--checkpoint runs/paper-seed0/checkpoints/40|best] [--seed 0] [--no-figures]
        [--baselines intercept pursuit] [--out DIR]
    python -m uavdef_jax.evaluate --checkpoint pretrained/default-5uav --num-uavs 30

The policy comes from a training run (`--run-dir`, its latest checkpoint unless
`--checkpoint`) or from a self-contained policy dir written by `uavdef_jax.export`
(`--checkpoint DIR` alone). Writes `<out>/eval.json` and a copy
`<out>/eval_<N>uav.json` that a later evaluation at another swarm size leaves
alone, and (unless `--no-figures`) `<out>/figures/`: `trajectory_<N>uav.png`,
`training_curves.png`, `parameter_stats.png`, replacing files of those names and
nothing else. `<out>` is `--out`, by default the run dir, or
`runs/eval/<policy dir name>` for a policy dir; it is refused if it is a file, a
policy dir or inside one, or inside a run's `checkpoints/` or `best_policy/`.
On bad input it prints one line `uavdef-evaluate: error: ...` and exits with 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavdef_jax import cli
from uavdef_jax.baselines import POLICIES
from uavdef_jax.config import ConfigError
from uavdef_jax.devices import DeviceError, start_devices
from uavdef_jax.evaluation.policies import UncheckedPolicyWarning
from uavdef_jax.evaluation.report import format_summary, positive_int
from uavdef_jax.evaluation.run import EVAL_ROOT, LEARNED, evaluate_run, format_comparison
from uavdef_jax.planner import PLANNER, format_compute
from uavdef_jax.rundir import RunDirError
from uavdef_jax.scenarios import SCENARIOS
from uavdef_jax.training.checkpoint import CheckpointError

COMMAND = "uavdef_jax.evaluate"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--run-dir", type=Path, default=None,
                        help="the training run's dir (omit it for a policy dir --checkpoint)")
    parser.add_argument("--num-uavs", type=positive_int, default=None,
                        help="swarm size, 1..64 (default: the trained one, or the scenario's)")
    parser.add_argument("--scenario", default=None, metavar="NAME",
                        help=f"evaluate in a registered scenario, of {list(SCENARIOS)} "
                             f"(default: the env it was trained in); writes "
                             f"eval_<scenario>.json beside eval.json")
    parser.add_argument("--episodes", type=positive_int, default=None,
                        help="episodes per policy (default: the config's train.eval_episodes)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a checkpoint dir or 'best' (default: the run's latest), or "
                             "without --run-dir a policy dir written by uavdef_jax.export")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"dir to write eval.json, eval_<N>uav.json and figures/ into "
                             f"(default: the run dir; for a policy dir {EVAL_ROOT}/<its "
                             f"name>); not a policy dir, nor inside a run's checkpoints/ or "
                             f"best_policy/")
    parser.add_argument("--baselines", nargs="*", choices=sorted(POLICIES) + [PLANNER],
                        default=None, metavar="NAME",
                        help=f"baselines to compare with, of {sorted(POLICIES)} (default: all; "
                        f"none if the flag has no names), and {PLANNER!r}: the PRIVILEGED "
                        f"planner (reads the true state; a ceiling estimate), only if named")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--no-figures", action="store_true", help="write eval.json only")
    parser.add_argument("--devices", type=positive_int, default=1, metavar="N",
                        help="split the episodes over N devices (on a CPU, one per core; "
                             "the same results)")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad run or checkpoint."""
    args = parse_args(argv)
    try:
        start_devices()
        with cli.reporting_warnings(COMMAND, UncheckedPolicyWarning):
            result = evaluate_run(args.run_dir, num_uavs=args.num_uavs, episodes=args.episodes,
                                  seed=args.seed, checkpoint=args.checkpoint,
                                  figures=not args.no_figures, baselines=args.baselines,
                                  out_dir=args.out, num_devices=args.devices,
                                  scenario=args.scenario)
    except (ConfigError, CheckpointError, RunDirError, DeviceError, ValueError,
            OSError) as error:
        return cli.report_error(COMMAND, error)
    print(f"checkpoint {result['checkpoint']} (trained with {result['train_num_uavs']} UAVs), "
          f"evaluated with {result['num_uavs']} UAVs"
          + (f" in scenario {result['scenario']}" if result["scenario"] else "")
          + f", seed {result['seed']}")
    print(format_summary(LEARNED, result[LEARNED]))
    print(format_comparison(result))
    if PLANNER in result["baselines"]:
        print(format_compute(result["baselines"][PLANNER]))
    for note in result["notes"]:
        print(f"note: {note}", file=sys.stderr)
    print("wrote " + ", ".join(result["files"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
