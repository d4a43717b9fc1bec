"""Export a run's policy to a small self-contained policy dir, to commit, share and evaluate.

    python -m uavdef_jax.export --run-dir runs/default --out pretrained/default-5uav
        [--checkpoint best|PATH] [--force]

The policy dir holds `config.yaml` (the run's resolved config), `metrics.csv`
(its training curves) and `policy/`: an orbax checkpoint in the layout of
`best_policy/<chunk>` with the actor parameters alone (item `policy`) and JSON
metadata (item `meta`: the source run and checkpoint, the chunk, the greedy
success it was selected with), a few hundred KB in all. `uavdef_jax.evaluate`
reads it without the run (`--checkpoint DIR`, `load_policy`), and refuses it
once its config.yaml is edited (the metadata holds config.yaml's sha256). The
export is built in a temporary sibling dir and renamed into place, so a failed
one leaves nothing behind. `--out` must lie outside every run dir and policy
dir; a non-empty `--out` is only replaced with `--force`, and never when it is
or holds a training run or holds another policy dir (the old dir is renamed
aside and deleted once the new one is in place). On bad input it prints one
line `uavdef-export: error: ...` and exits with 2.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from uavdef_jax import cli
from uavdef_jax.config import ConfigError
from uavdef_jax.evaluation.export import ExportError, export_policy
from uavdef_jax.rundir import POLICY_DIR, RunDirError
from uavdef_jax.training.checkpoint import BEST, CheckpointError, disk_bytes, read_meta

COMMAND = "uavdef_jax.export"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = cli.parser(COMMAND, __doc__)
    parser.add_argument("--run-dir", type=Path, required=True, help="the training run's dir")
    parser.add_argument("--out", type=Path, required=True,
                        help="the policy dir to write, outside every run dir and policy dir")
    parser.add_argument("--checkpoint", default=BEST,
                        help="'best' (default: the best greedy policy) or a checkpoint dir")
    parser.add_argument("--force", action="store_true",
                        help="replace a non-empty --out: an exported policy dir or a dir of "
                             "other files, never a dir that is or holds a run")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on bad input."""
    args = parse_args(argv)
    try:
        out_dir = export_policy(args.run_dir, args.out, args.checkpoint, force=args.force)
    except (ConfigError, CheckpointError, RunDirError, ExportError, OSError) as error:
        return cli.report_error(COMMAND, error)
    meta = read_meta(out_dir / POLICY_DIR)
    greedy = meta["greedy_success_rate"]
    print(f"exported {meta['source_checkpoint']} (chunk {meta['chunks']}, greedy success "
          f"{'not logged' if greedy is None else f'{greedy:.3f}'}) to {out_dir} "
          f"({disk_bytes(out_dir) / 1024:.0f} KiB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
