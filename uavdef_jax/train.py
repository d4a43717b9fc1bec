"""Train the UAV swarm with DDPG: `python train.py --num-envs 4096` (or `uavdef-train`).

Loads a YAML config (default `configs/default.yaml`), applies the command-line
overrides, trains into `--run-dir` (metrics.csv, checkpoints, the resolved
config) and prints a summary. `--resume` continues an interrupted run.

`--sweep configs/sweeps/<name>.yaml` trains a sweep's variants x seeds instead,
as few compiled programs as possible (`uavdef_jax.experiments.sweep`), into
`--run-dir` (default runs/<name>), then ranks the variants in summary.csv.
`--pbt configs/pbt/<name>.yaml` trains populations with population-based
training (`uavdef_jax.experiments.pbt`), then names each one's best member.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from uavdef_jax import cli

COMMAND = "uavdef_jax.train"
DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", type=Path,
                        help="YAML config (default: configs/default.yaml)")
    parser.add_argument("--sweep", type=Path,
                        help="a sweep file (configs/sweeps/*.yaml): train its variants x "
                             "seeds, then rank them (--seeds replaces its seeds)")
    parser.add_argument("--pbt", type=Path,
                        help="a PBT file (configs/pbt/*.yaml): train its populations with "
                             "population-based training (--seeds replaces its seeds)")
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
    parser.add_argument("--devices", type=_device_count, metavar="N",
                        help="train data-parallel over N devices (train.num_devices): on a "
                             "CPU, one per core; 'all': the most devices JAX sees that the "
                             "config's sizes divide evenly (with --pbt: the members spread "
                             "over N devices, each whole on one)")
    parser.add_argument("--distributed", action="store_true",
                        help="join a multi-process run (jax.distributed) from "
                             "JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES and JAX_PROCESS_ID "
                             "or the cluster's own variables; --devices then counts the "
                             "devices of all processes (docs/scaling.md)")
    parser.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    return parser.parse_args(argv)


def _device_count(text: str) -> int | str:
    """`--devices`: a whole number (the config checks its range) or 'all'."""
    if text == "all":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is neither a whole number nor 'all'") from None


def _devices_override(args: argparse.Namespace, overrides: list[str]) -> list[str]:
    """The `train.num_devices` override of `--devices`, 'all' resolved (empty without it).

    'all' takes the most of JAX's devices that every config of the run (each sweep
    variant) splits evenly: its sizes are loaded without the override to find it.
    """
    if args.devices is None or args.pbt is not None:
        return []  # PBT spreads its members over the devices (`_run_pbt`)
    if args.devices != "all":
        return [f"train.num_devices={args.devices}"]
    import jax

    from uavdef_jax.config import largest_device_count, load_config

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        if args.sweep is not None:
            from uavdef_jax.experiments.sweep import load_sweep

            configs = [v.config for v in load_sweep(args.sweep, overrides).variants]
        else:
            configs = [load_config(args.config or DEFAULT_CONFIG, overrides)]
    return [f"train.num_devices={largest_device_count(configs, len(jax.devices()))}"]


def _load_config_reporting_warnings(path: Path, overrides: list[str]):
    """`load_config`, printing each learning-budget warning as `train.py: warning: ...`."""
    from uavdef_jax.config import LearningBudgetWarning, load_config

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", LearningBudgetWarning)
        config = load_config(path, overrides)
    for warning in caught:
        if issubclass(warning.category, LearningBudgetWarning):
            print(f"{cli.NAMES[COMMAND]}: warning: {warning.message}", file=sys.stderr)
        else:
            warnings.showwarning(warning.message, warning.category, warning.filename,
                                 warning.lineno)
    return config


def _run_sweep(args: argparse.Namespace, overrides: list[str]) -> int:
    from uavdef_jax.config import ConfigError
    from uavdef_jax.devices import DeviceError
    from uavdef_jax.experiments.sweep import (
        format_summary_table,
        load_sweep,
        summarize_sweep,
        train_sweep,
    )
    from uavdef_jax.rundir import RunDirError
    from uavdef_jax.training.checkpoint import CheckpointError

    try:
        sweep = load_sweep(args.sweep, overrides, seeds=args.seeds)
        out = args.run_dir or Path("runs") / sweep.name
        timings = train_sweep(sweep, out, resume=args.resume, progress=not args.no_progress)
        summary_start = time.perf_counter()
        rows = summarize_sweep(sweep, out)
        summary_s = time.perf_counter() - summary_start
    except (ConfigError, CheckpointError, RunDirError, DeviceError) as error:
        return cli.report_error(COMMAND, error)
    for timing in timings:
        print(f"group {timing['group']}: {timing['members']} members in one program, "
              f"{timing['seconds']:.0f} s")
    print(f"summary: {len(sweep.variants)} variants evaluated in {summary_s:.0f} s")
    print(format_summary_table(rows))
    print(f"sweep dir: {out} (summary.csv, summary.json, summary.png; {_disk_use(out)})")
    return 0


def _run_pbt(args: argparse.Namespace, overrides: list[str]) -> int:
    from uavdef_jax.config import ConfigError
    from uavdef_jax.devices import DeviceError
    from uavdef_jax.experiments.pbt import (
        format_summary,
        largest_member_devices,
        load_pbt,
        summarize_pbt,
        train_pbt,
    )
    from uavdef_jax.rundir import RunDirError
    from uavdef_jax.training.checkpoint import CheckpointError

    try:
        spec = load_pbt(args.pbt, overrides, seeds=args.seeds)
        devices = args.devices or 1
        if devices == "all":
            import jax

            devices = largest_member_devices(spec, len(jax.devices()))
        out = args.run_dir or Path("runs") / spec.name
        start = time.perf_counter()
        trained = train_pbt(spec, out, resume=args.resume, progress=not args.no_progress,
                            devices=devices)
        train_s = time.perf_counter() - start
        rows = summarize_pbt(spec, out)
    except (ConfigError, CheckpointError, RunDirError, DeviceError) as error:
        return cli.report_error(COMMAND, error)
    print(f"pbt: {trained['members']} members of {len(spec.seeds)} population(s) in one "
          f"program, {train_s:.0f} s")
    print(format_summary(rows))
    print(f"pbt dir: {out} (pbt.csv, pbt.png, summary.json; {_disk_use(out)})")
    return 0


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on a bad config or run dir."""
    args = parse_args(argv)
    from uavdef_jax.devices import DeviceError, start_devices

    try:
        start_devices(distributed=args.distributed)
    except DeviceError as error:
        return cli.report_error(COMMAND, error)
    from uavdef_jax.config import ConfigError
    from uavdef_jax.rundir import RunDirError
    from uavdef_jax.training.checkpoint import CheckpointError
    from uavdef_jax.training.runner import run_training

    overrides = list(args.overrides)
    for flag, key in (("num_envs", "train.num_envs"), ("total_env_steps", "train.total_env_steps"),
                      ("seed", "train.seed")):
        if getattr(args, flag) is not None:
            overrides.append(f"{key}={getattr(args, flag)}")
    try:
        overrides += _devices_override(args, overrides)
    except ConfigError as error:
        return cli.report_error(COMMAND, error)
    if args.sweep is not None and args.pbt is not None:
        return cli.report_error(COMMAND, "give --sweep or --pbt, not both")
    if args.sweep is not None:
        if args.config is not None or args.seed is not None:
            return cli.report_error(COMMAND, "--sweep takes its base config and seeds from the "
                                    "sweep file; drop --config and --seed (--seeds replaces "
                                    "the file's seeds)")
        if args.distributed:
            return cli.report_error(COMMAND, "--sweep does not run --distributed yet; train the "
                                    "sweep on one host (its members and --devices share that "
                                    "host's devices)")
        return _run_sweep(args, overrides)
    if args.pbt is not None:
        if args.config is not None or args.seed is not None:
            return cli.report_error(COMMAND, "--pbt takes its base config and seeds from the "
                                    "PBT file; drop --config and --seed (--seeds replaces "
                                    "the file's seeds)")
        if args.distributed:
            return cli.report_error(COMMAND, "--pbt does not run --distributed yet; train the "
                                    "populations on one host")
        return _run_pbt(args, overrides)
    config_path = args.config or DEFAULT_CONFIG
    try:
        config = _load_config_reporting_warnings(config_path, overrides)
        default_name = (f"{config_path.stem}-seeds" if args.seeds else
                        f"{config_path.stem}-seed{config.train.seed}")
        run_dir = args.run_dir or Path("runs") / default_name
        result = run_training(config, run_dir, resume=args.resume, progress=not args.no_progress,
                              seeds=args.seeds)
    except (ConfigError, CheckpointError, RunDirError, DeviceError) as error:
        return cli.report_error(COMMAND, error)
    rows = result.seed_rows or ([result.last_row] if result.last_row else [])
    for seed, row in zip(args.seeds or [config.train.seed], rows, strict=False):
        print(f"seed {seed}: trained {row['env_steps']} env steps ({row['agent_steps']} agent "
              f"steps, {row['updates']} updates, {row['episodes']} episodes) in "
              f"{row['wall_time_s']:.0f} s; last chunk: success {row['success_rate']:.3f} "
              f"(with exploration noise), greedy {row['greedy_success_rate']:.3f}, return "
              f"{row['return_mean']:.1f}")
    if not rows:
        print("the run was already complete; nothing to train")
    print(f"run dir: {result.run_dir} ({_disk_use(result.run_dir)})")
    return 0


def _disk_use(run_dir: Path) -> str:
    """``N MB on disk, checkpoints M MB``: what a run (or a sweep) dir holds."""
    from uavdef_jax.rundir import CHECKPOINT_DIR
    from uavdef_jax.training.checkpoint import disk_bytes
    from uavdef_jax.training.runner import format_bytes

    checkpoints = sum(disk_bytes(path) for path in run_dir.rglob(CHECKPOINT_DIR))
    return f"{format_bytes(disk_bytes(run_dir))} on disk, checkpoints {format_bytes(checkpoints)}"


if __name__ == "__main__":
    sys.exit(main())
