"""The table of every registered scenario: what changes and each baseline's success.

    python -m uavdef_jax.experiments.scenarios [--episodes 10000] [--seed 0] \
        [--out docs/scenarios.md] [--json docs/scenarios.json]

Every baseline (random, pursuit, intercept) plays the same `--episodes` episodes of each
scenario of `uavdef_jax.scenarios.SCENARIOS`. Writes the Markdown table (with 95% Wilson
intervals) and the JSON it comes from. On bad input it prints one line
`uavdef-scenarios: error: ...` and exits with 2.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from uavdef_jax import cli
from uavdef_jax.checks import check_seed
from uavdef_jax.evaluation.report import positive_int, write_json
from uavdef_jax.evaluation.run import evaluate_baseline
from uavdef_jax.files import check_output_file, write_text_atomically
from uavdef_jax.scenarios import SCENARIOS, Scenario

COMMAND = "uavdef_jax.experiments.scenarios"
BASELINES = ("random", "pursuit", "intercept")


def describe_overrides(scenario: Scenario) -> str:
    """`field=value` for each of the scenario's overrides, or "MODEL.md's defaults"."""
    if not scenario.overrides:
        return "MODEL.md's defaults"
    return ", ".join(f"{name}={_plain(value)}" for name, value in scenario.overrides.items())


def _plain(value: Any) -> str:
    if isinstance(value, tuple):
        return "(" + ", ".join(_plain(v) for v in value) + ")"
    return f"{value:g}" if isinstance(value, float) else str(value)


def evaluate_scenarios(episodes: int, seed: int = 0) -> dict[str, Any]:
    """Every baseline's summary (`summarize_outcomes`) in every scenario, JSON-ready."""
    check_seed(seed)
    rows = {}
    for name, scenario in SCENARIOS.items():
        start = time.perf_counter()
        params = scenario.make_params()
        rows[name] = {
            "num_uavs": scenario.num_uavs,
            "overrides": {k: list(v) if isinstance(v, tuple) else v
                          for k, v in scenario.overrides.items()},
            "hard_because": scenario.hard_because,
            "baselines": {policy: evaluate_baseline(policy, params, episodes, seed)
                          for policy in BASELINES},
        }
        rows[name]["seconds_including_compile"] = time.perf_counter() - start
    return {"episodes": episodes, "seed": seed, "scenarios": rows}


def _cell(summary: dict[str, Any]) -> str:
    low, high = summary["success_ci95"]
    return f"{summary['success_rate']:.1%} [{low:.1%}, {high:.1%}]"


def format_table(result: dict[str, Any]) -> str:
    """The Markdown document of `evaluate_scenarios`'s result."""
    lines = [
        "# Scenarios",
        "",
        "Written by `python -m uavdef_jax.experiments.scenarios --episodes "
        f"{result['episodes']} --seed {result['seed']}`; do not edit by hand. Every "
        "scenario is `uavdef_jax.make(\"<name>\")` (`uavdef_jax/scenarios.py`), "
        "`env.scenario: <name>` in a config, `--scenario <name>` on the command lines. "
        f"Each baseline plays the same {result['episodes']} episodes of a scenario; "
        "success with its 95% Wilson interval. A scenario never changes under its name: "
        "a change is registered under the next version.",
        "",
        "| scenario | UAVs | what changes | what makes it hard | random | pursuit | "
        "intercept |",
        "|---|---|---|---|---|---|---|",
    ]
    for name, row in result["scenarios"].items():
        scenario = SCENARIOS[name]
        cells = " | ".join(_cell(row["baselines"][policy]) for policy in BASELINES)
        lines.append(f"| `{name}` | {row['num_uavs']} | {describe_overrides(scenario)} | "
                     f"{row['hard_because']} | {cells} |")
    return "\n".join(lines) + "\n"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--episodes", type=positive_int, default=10000,
                        help="episodes per baseline and scenario (default: 10000)")
    parser.add_argument("--seed", type=int, default=0, help="PRNG seed of the episodes")
    parser.add_argument("--out", type=Path, default=Path("docs/scenarios.md"))
    parser.add_argument("--json", type=Path, default=Path("docs/scenarios.json"))
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on bad input."""
    args = parse_args(argv)
    try:
        check_seed(args.seed)
        check_output_file(args.out, "--out")
        check_output_file(args.json, "--json")
        result = evaluate_scenarios(args.episodes, args.seed)
        write_json(args.json, result)
        write_text_atomically(args.out, format_table(result))
    except (ValueError, OSError) as error:
        return cli.report_error(COMMAND, error)
    print(format_table(result))
    print(f"wrote {args.out}, {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
