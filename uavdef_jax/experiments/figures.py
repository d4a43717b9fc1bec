"""Paper-style result figures of a multi-seed sweep, its policy and its swarm-size evaluation.

    python -m uavdef_jax.experiments.figures --sweep runs/default-seeds \
        --policy runs/default-seeds/seed_0
        [--sweep-eval runs/default-seeds/sweep_eval.json] [--out docs/figures]
        [--episode-seed 0] [--search-keys 50]

`--sweep` holds one run dir per seed (`seed_<s>/metrics.csv`); `--policy` is a
policy dir written by `uavdef_jax.export` or a run dir (its best policy,
`best_policy/`), whose greedy episodes are recorded. Writes to `--out`:
`episode_reward.png` (paper Fig. 20), `success_rate.png` (Fig. 21),
`sample_efficiency.png`, `layer_stats_<actor|critic>.png` (Figs. 13-18, first
seed), `trajectory_<5|30>uav_<pure_pursuit|collision_course>.png` (Figs.
22-23), `swarm_size.png` (from the sweep eval JSON; skipped with a note when
that file does not exist), `episode_5uav.gif` and `time_to_threshold.md`
(when each seed's greedy success first reached 95% and 99%). It writes only
these names into `--out` (default `docs/figures`), replacing files of the same
names; an `--out` that is a file, a policy dir or inside one, or inside a run's
`checkpoints/` or `best_policy/` is refused. On missing or invalid inputs it
prints one line `uavdef-figures: error: ...` and exits with code 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavdef_jax import cli
from uavdef_jax.config import ConfigError
from uavdef_jax.evaluation.paper_figures import SEARCH_KEYS, make_figures
from uavdef_jax.evaluation.policies import UncheckedPolicyWarning
from uavdef_jax.evaluation.report import positive_int
from uavdef_jax.rundir import SEED_DIR_PREFIX, SWEEP_EVAL_FILE, RunDirError
from uavdef_jax.training.checkpoint import CheckpointError

COMMAND = "uavdef_jax.experiments.figures"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--sweep", type=Path, required=True,
                        help=f"a multi-seed sweep dir ({SEED_DIR_PREFIX}<seed>/ run dirs)")
    parser.add_argument("--policy", type=Path, required=True,
                        help="a policy dir (uavdef_jax.export) or a run dir (its best "
                             "policy) whose episodes are recorded (trajectories, GIF)")
    parser.add_argument("--sweep-eval", type=Path, default=None,
                        help=f"swarm-size evaluation JSON (default: <sweep>/{SWEEP_EVAL_FILE})")
    parser.add_argument("--out", type=Path, default=Path("docs/figures"),
                        help="output dir (default: docs/figures); only the figures listed "
                             "above are written there")
    parser.add_argument("--episode-seed", type=int, default=0,
                        help="PRNG seed of the recorded episodes")
    parser.add_argument("--search-keys", type=positive_int, default=SEARCH_KEYS,
                        help="episodes tried per trajectory figure to find one the policy wins "
                             f"(default: {SEARCH_KEYS})")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad input."""
    args = parse_args(argv)
    sweep_eval = args.sweep_eval or args.sweep / SWEEP_EVAL_FILE
    try:
        with cli.reporting_warnings(COMMAND, UncheckedPolicyWarning):
            paths = make_figures(args.sweep, args.policy, sweep_eval, args.out,
                                 args.episode_seed, args.search_keys,
                                 note=lambda text: print(f"note: {text}", file=sys.stderr))
    except (ValueError, RunDirError, ConfigError, CheckpointError, OSError) as error:
        return cli.report_error(COMMAND, error)
    print("wrote " + ", ".join(str(path) for path in paths))
    return 0


if __name__ == "__main__":
    sys.exit(main())
