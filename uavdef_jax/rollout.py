"""Batched rollout of a baseline policy: success rate, outcome breakdown, one picture.

    python -m uavdef_jax.rollout --policy pursuit --num-uavs 5 --episodes 4096 --plot out.png
    python -m uavdef_jax.rollout --policy intercept --scenario hard-3uav-v1 --episodes 10000
    python -m uavdef_jax.rollout --policy planner --scenario hard-3uav-v1 --episodes 1000 \
        [--planner-samples 64] [--planner-iterations 3] [--planner-elites 8] \
        [--planner-horizon 80] [--planner-futures 0]

`--policy planner` is the PRIVILEGED model-predictive planner (`uavdef_jax.planner`: it
reads the true env state, an estimate of the scenario's ceiling, never a learner); it
has no `--plot`.

Writes only the files that `--plot` and `--json` name. On bad input it prints one line
`uavdef-rollout: error: ...` and exits with 2.
"""

from __future__ import annotations

import argparse
import json
import sys

from uavdef_jax import cli
from uavdef_jax.baselines import POLICIES
from uavdef_jax.evaluation.report import format_summary, positive_int, write_json
from uavdef_jax.evaluation.run import evaluate_baseline, evaluate_planner, plot_baseline_episode
from uavdef_jax.planner import DEFAULT_CONFIG, PLANNER, PlannerConfig, format_compute
from uavdef_jax.rundir import RunDirError
from uavdef_jax.scenarios import SCENARIOS, resolve_params

COMMAND = "uavdef_jax.rollout"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--policy", default="pursuit", choices=sorted(POLICIES) + [PLANNER])
    parser.add_argument("--scenario", default=None, metavar="NAME",
                        help=f"a registered scenario, of {list(SCENARIOS)} (default: MODEL.md's "
                             f"model with --num-uavs UAVs); --set overrides go on top")
    parser.add_argument("--num-uavs", type=positive_int, default=None,
                        help="swarm size (default 5, or the scenario's)")
    parser.add_argument("--episodes", type=positive_int, default=4096)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", default=None, help="save one episode's trajectory here")
    parser.add_argument("--json", default=None, help="write the summary as JSON here")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="FIELD=VALUE", help="override an EnvParams field (repeatable)")
    for flag, field in PLANNER_FLAGS.items():
        parser.add_argument(flag, dest=field, type=int, default=None,
                            help=f"--policy {PLANNER} only: PlannerConfig.{field} (default "
                                 f"{getattr(DEFAULT_CONFIG, field)})")
    return parser.parse_args(argv)


PLANNER_FLAGS = {"--planner-samples": "num_samples", "--planner-iterations": "num_iterations",
                 "--planner-elites": "num_elites", "--planner-horizon": "horizon",
                 "--planner-futures": "num_futures"}


def planner_config(args: argparse.Namespace) -> PlannerConfig | None:
    """The `PlannerConfig` of the planner flags (None unless `--policy planner`).

    Raises ValueError for a planner flag given with another policy, or a bad knob.
    """
    given = {field: getattr(args, field) for field in PLANNER_FLAGS.values()
             if getattr(args, field) is not None}
    if args.policy != PLANNER:
        if given:
            flags = [flag for flag, field in PLANNER_FLAGS.items() if field in given]
            raise ValueError(f"{', '.join(flags)}: these flags apply only to --policy {PLANNER}")
        return None
    if args.plot:
        raise ValueError(f"--plot is not available for --policy {PLANNER}")
    return PlannerConfig(**given)


def parse_overrides(pairs: list[str]) -> dict:
    """`["dt=0.05", "target_velocity=[1, 0]"]` -> `{"dt": 0.05, ...}` (values parsed as JSON)."""
    overrides = {}
    for pair in pairs:
        name, sep, text = pair.partition("=")
        if not sep or not name:
            raise ValueError(f"--set expects FIELD=VALUE, got {pair!r}")
        if name == "num_uavs":
            raise ValueError("set the swarm size with --num-uavs, not --set num_uavs")
        try:
            overrides[name] = json.loads(text)
        except json.JSONDecodeError:
            overrides[name] = text
    return overrides


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on invalid env params."""
    args = parse_args(argv)
    try:
        config = planner_config(args)
        params = resolve_params(args.scenario, args.num_uavs, **parse_overrides(args.overrides))
        if config is None:
            summary = evaluate_baseline(args.policy, params, args.episodes, args.seed)
            print(format_summary(args.policy, summary))
        else:
            summary = evaluate_planner(params, args.episodes, args.seed, config)
            print(format_summary(f"{PLANNER} (privileged)", summary))
            print(format_compute(summary))
        if args.json:
            write_json(args.json, summary)
        if args.plot:
            print(f"trajectory figure: "
                  f"{plot_baseline_episode(args.policy, params, args.plot, args.seed)}")
    except (ValueError, RunDirError, OSError) as error:
        return cli.report_error(COMMAND, error)
    return 0


if __name__ == "__main__":
    sys.exit(main())
