"""Batched rollout of a baseline policy: success rate, outcome breakdown, one picture.

    python -m uavdef_jax.rollout --policy pursuit --num-uavs 5 --episodes 4096 --plot out.png
    python -m uavdef_jax.rollout --policy intercept --scenario hard-3uav-v1 --episodes 10000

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
from uavdef_jax.evaluation.run import evaluate_baseline, plot_baseline_episode
from uavdef_jax.rundir import RunDirError
from uavdef_jax.scenarios import SCENARIOS, resolve_params

COMMAND = "uavdef_jax.rollout"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--policy", default="pursuit", choices=sorted(POLICIES))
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
    return parser.parse_args(argv)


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
        params = resolve_params(args.scenario, args.num_uavs, **parse_overrides(args.overrides))
        summary = evaluate_baseline(args.policy, params, args.episodes, args.seed)
        print(format_summary(args.policy, summary))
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
