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
`training_curves.png`, `parameter_stats.png`. `<out>` is `--out`, by default the
run dir, or `runs/eval/<policy dir name>` for a policy dir (never the policy dir).
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uavdef_jax.agents.ddpg import DDPG, Params, make_ddpg
from uavdef_jax.baselines import POLICIES, Policy, get_policy, require_paper_observation
from uavdef_jax.config import Config, ConfigError, load_config
from uavdef_jax.devices import DeviceError, start_devices
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.params import EnvParams
from uavdef_jax.evaluation import record_episode, run_episodes, summarize_outcomes
from uavdef_jax.evaluation.report import format_summary, positive_int, write_json
from uavdef_jax.training.checkpoint import (
    BEST,
    CheckpointError,
    read_meta,
    resolve_checkpoint,
    restore_policy,
)
from uavdef_jax.training.runner import CONFIG_FILE, METRICS_FILE, RunDirError
from uavdef_jax.viz import plot_trajectory
from uavdef_jax.viz.curves import (
    load_metrics,
    plot_parameter_stats,
    plot_training_curves,
    save_figure,
)

EVAL_FILE = "eval.json"
FIGURES_DIR = "figures"
POLICY_DIR = "policy"  # in a policy dir (`uavdef_jax.export`): the actor's orbax checkpoint
EVAL_ROOT = Path("runs") / "eval"  # default outputs of a policy dir: EVAL_ROOT / <its name>
LEARNED = "learned"

# How the learned policy's 95% interval relates to a baseline's: the verdict and its wording.
VERDICTS = {
    "better": "beats {names}",
    "worse": "is worse than {names}",
    "overlapping": "is not distinguishable from {names} (intervals overlap)",
}


def load_run_config(run_dir: Path) -> Config:
    """The resolved config a run saved in `run_dir/config.yaml`.

    Raises:
        RunDirError: the run dir or its config file does not exist.
        ConfigError: the config file is invalid.
    """
    if not run_dir.is_dir():
        raise RunDirError(f"run dir {str(run_dir)!r} does not exist")
    if not (run_dir / CONFIG_FILE).is_file():
        raise RunDirError(f"run dir {str(run_dir)!r} holds no run ({CONFIG_FILE} missing)")
    return load_config(run_dir / CONFIG_FILE)


def greedy_policy(agent: DDPG, actor_params: Params) -> Policy:
    """The learned actor without exploration noise, as a `policy(key, obs [N, D], params)`.

    Returns actions [N, 2] in physical units. The parameters are baked into the
    closure, so each call of this function compiles its own rollout.
    """

    def policy(key: jax.Array, obs: jax.Array, params: EnvParams) -> jax.Array:
        del key, params
        return agent.act(actor_params, obs)

    return policy


def restore_actor(agent: DDPG, params: EnvParams, path: Path) -> Params:
    """The actor parameters of checkpoint `path`, checked against `agent`'s shapes.

    Raises CheckpointError if the checkpoint is partial or its actor has other shapes.
    """
    template = jax.eval_shape(agent.actor.init, jax.random.key(0),
                              jnp.zeros((params.observation_dim,), jnp.float32))
    return restore_policy(path, template)


class LoadedPolicy(NamedTuple):
    """A trained actor ready to act (`greedy_policy(agent, actor_params)`) and its origin."""

    config: Config  # the config it was trained with
    agent: DDPG  # the networks of `config.agent`, bound to the trained action bounds
    actor_params: Params
    checkpoint: Path  # the orbax checkpoint dir the actor was restored from
    meta: dict[str, Any]  # that checkpoint's metadata (`chunks`, ...)
    source: Path  # the run dir or policy dir; its metrics.csv holds the training curves


def _load(config: Config, source: Path, path: Path) -> LoadedPolicy:
    params = config.env.make_params()
    agent = make_ddpg(config.agent, (params.accel_tangential_max, params.accel_normal_max),
                      num_neighbours=params.num_neighbours)
    actor_params = restore_actor(agent, params, path)
    return LoadedPolicy(config, agent, actor_params, path, read_meta(path), source)


def is_policy_dir(path: str | Path) -> bool:
    """Whether `path` looks like a policy dir written by `uavdef_jax.export`."""
    path = Path(path)
    return (path / CONFIG_FILE).is_file() and (path / POLICY_DIR).is_dir()


def load_policy(path: str | Path) -> LoadedPolicy:
    """The policy of a self-contained policy dir written by `uavdef_jax.export`.

    `path` holds `config.yaml` and `policy/` (an orbax checkpoint with the
    actor parameters and its metadata). The actor maps observations [..., 34]
    to actions [..., 2] in units/s^2 at any swarm size.

    Raises:
        CheckpointError: `path` is not a policy dir, or its policy is partial,
            corrupt or does not fit its config.
        ConfigError: its config.yaml is invalid.
    """
    path = Path(path)
    missing = [name for name in (CONFIG_FILE, POLICY_DIR) if not (path / name).exists()]
    if not path.is_dir() or missing:
        found = "does not exist" if not path.is_dir() else f"lacks {missing}"
        raise CheckpointError(f"{str(path)!r} is not a policy dir written by `python -m "
                              f"uavdef_jax.export` (config.yaml and policy/): it {found}")
    return _load(load_config(path / CONFIG_FILE), path, path / POLICY_DIR)


def load_run_policy(run_dir: str | Path, checkpoint: str | Path | None = None) -> LoadedPolicy:
    """The policy of a training run: `checkpoint` (a dir, or ``"best"``), by default the latest.

    Raises:
        RunDirError, ConfigError: no usable run in `run_dir`.
        CheckpointError: no, partial or incompatible checkpoint.
    """
    run_dir = Path(run_dir)
    return _load(load_run_config(run_dir), run_dir, resolve_checkpoint(run_dir, checkpoint))


def load_evaluated_policy(run_dir: str | Path | None,
                          checkpoint: str | Path | None) -> LoadedPolicy:
    """What `evaluate_run` evaluates: a run's checkpoint, or a policy dir given alone.

    Raises RunDirError if the two are combined in a way that names no policy;
    otherwise what `load_policy` or `load_run_policy` raise.
    """
    if run_dir is None:
        if checkpoint is None or str(checkpoint) == BEST:
            raise RunDirError("no run dir: give --run-dir, or --checkpoint a policy dir written "
                              "by `python -m uavdef_jax.export`")
        if (Path(checkpoint) / CONFIG_FILE).is_file() and not is_policy_dir(checkpoint):
            raise RunDirError(f"{str(checkpoint)!r} is a training run, not a policy dir; pass "
                              f"it as --run-dir")
        return load_policy(checkpoint)
    if checkpoint is not None and is_policy_dir(checkpoint):
        raise RunDirError(f"checkpoint {str(checkpoint)!r} is a policy dir with its own config; "
                          f"evaluate it without --run-dir (--out sets where results go)")
    if is_policy_dir(run_dir):
        raise RunDirError(f"{str(run_dir)!r} is a policy dir written by `python -m "
                          f"uavdef_jax.export`, not a run; pass it as --checkpoint")
    return load_run_policy(run_dir, checkpoint)


def output_dir(loaded: LoadedPolicy, out_dir: str | Path | None = None) -> Path:
    """Where an evaluation of `loaded` writes: `out_dir`, else its run dir or EVAL_ROOT/<name>.

    Raises ValueError if that is inside a policy dir (which stays as exported).
    """
    policy_dir = is_policy_dir(loaded.source)
    if out_dir is None:
        out_dir = EVAL_ROOT / loaded.source.resolve().name if policy_dir else loaded.source
    out_dir = Path(out_dir)
    if policy_dir and out_dir.resolve().is_relative_to(loaded.source.resolve()):
        raise ValueError(f"output dir {str(out_dir)!r} is inside the policy dir "
                         f"{str(loaded.source)!r}, which stays as exported; choose another --out")
    return out_dir


def evaluation_keys(seed: int) -> tuple[jax.Array, jax.Array]:
    """(key of the evaluation episodes, key of the recorded episode) of evaluation seed `seed`."""
    key_eval, key_plot = jax.random.split(jax.random.key(seed))
    return key_eval, key_plot


def compare(learned: dict, baseline: dict) -> str:
    """A key of `VERDICTS`: "better"/"worse" when the 95% intervals are disjoint."""
    low, high = learned["success_ci95"]
    baseline_low, baseline_high = baseline["success_ci95"]
    if low > baseline_high:
        return "better"
    if high < baseline_low:
        return "worse"
    return "overlapping"


def evaluate_run(run_dir: str | Path | None, num_uavs: int | None = None,
                 episodes: int | None = None, seed: int = 0,
                 checkpoint: str | Path | None = None, figures: bool = True,
                 baselines: Sequence[str] | None = None,
                 out_dir: str | Path | None = None, num_devices: int = 1) -> dict[str, Any]:
    """Evaluate a greedy policy and the baselines on the same episodes; write eval.json.

    Args:
        run_dir: a dir written by `run_training` (config.yaml, checkpoints/, metrics.csv),
            or None to evaluate the policy dir `checkpoint`.
        num_uavs: swarm size to evaluate at, 1..64 (default: the trained one).
        episodes: episodes per policy (default: the config's `train.eval_episodes`).
        seed: PRNG seed; every policy plays the episodes drawn from it.
        checkpoint: a checkpoint dir of the run or ``"best"`` (default: the run's
            latest); without `run_dir`, a policy dir written by `uavdef_jax.export`.
        figures: also write the trajectory, training-curve and parameter figures.
        baselines: names from `POLICIES` to compare with (default: all of them).
        out_dir: where to write (default: `output_dir`: the run dir, or
            `EVAL_ROOT/<policy dir name>`; never inside a policy dir).
        num_devices: split the episodes over this many devices (the same results).

    Returns:
        The JSON-ready result that was written to `out_dir/eval.json` and
        `out_dir/eval_<num_uavs>uav.json`: `learned` and `baselines[name]`
        summaries (`summarize_outcomes`), `comparison[name]` (a `VERDICTS` key),
        the settings, `files` written and `notes` on anything skipped.

    Raises:
        RunDirError, ConfigError: no usable run in `run_dir` and no policy dir.
        CheckpointError: no, partial or incompatible checkpoint or policy dir.
        ValueError: `num_uavs` outside 1..64, `episodes` < 1, an unknown baseline
            or `out_dir` inside a policy dir.
    """
    baseline_policies = {name: get_policy(name) for name in
                         (POLICIES if baselines is None else baselines)}
    if episodes is not None and episodes < 1:
        raise ValueError(f"episodes={episodes} must be >= 1")
    loaded = load_evaluated_policy(run_dir, checkpoint)
    out_dir = output_dir(loaded, out_dir)
    config = loaded.config
    episodes = config.train.eval_episodes if episodes is None else episodes
    params = config.env.make_params(num_uavs)
    num_uavs = params.num_uavs
    policy = greedy_policy(loaded.agent, loaded.actor_params)

    env = UAVDefenseEnv()
    key_eval, key_plot = evaluation_keys(seed)
    notes = []
    start = time.perf_counter()
    learned = summarize_outcomes(run_episodes(env, policy, params, key_eval, episodes,
                                              num_devices))
    baseline_summaries = {}
    try:
        require_paper_observation(params)
    except ValueError as error:
        notes.append(f"baselines skipped: {error}")
    else:
        baseline_summaries = {
            name: summarize_outcomes(run_episodes(env, baseline, params, key_eval, episodes,
                                                  num_devices))
            for name, baseline in baseline_policies.items()}
    result = {
        "run_dir": None if run_dir is None else str(run_dir),
        "policy_dir": str(loaded.source) if run_dir is None else None,
        "out_dir": str(out_dir),
        "checkpoint": str(loaded.checkpoint),
        "checkpoint_chunks": loaded.meta.get("chunks"),
        "num_uavs": num_uavs,
        "train_num_uavs": config.env.num_uavs,
        "episodes": episodes,
        "seed": seed,
        LEARNED: learned,
        "baselines": baseline_summaries,
        "comparison": {name: compare(learned, s) for name, s in baseline_summaries.items()},
        "seconds_including_compile": time.perf_counter() - start,
        "files": [],
        "notes": notes,
    }
    if figures:
        result["files"] += write_figures(out_dir, loaded.source / METRICS_FILE, env, policy,
                                         params, key_plot, notes)
    eval_path, copy_path = out_dir / EVAL_FILE, out_dir / f"eval_{num_uavs}uav.json"
    result["files"] += [str(eval_path), str(copy_path)]
    write_json(eval_path, result)
    shutil.copyfile(eval_path, copy_path)
    return result


def write_figures(out_dir: Path, metrics_path: Path, env: UAVDefenseEnv, policy: Policy,
                  params: EnvParams, key: jax.Array, notes: list[str]) -> list[str]:
    """Write one recorded episode of `policy` and the training figures of `metrics_path`.

    Figures go to `out_dir/figures/`; without a readable metrics.csv the
    training figures are skipped and a note is appended to `notes`.
    Returns the paths written.
    """
    directory = out_dir / FIGURES_DIR
    trajectory = record_episode(env, policy, params, key)
    paths = [plot_trajectory(trajectory, directory / f"trajectory_{params.num_uavs}uav.png",
                             title=f"{LEARNED}, {params.num_uavs} UAVs: ")]
    try:
        metrics = load_metrics(metrics_path)
    except (OSError, ValueError) as error:
        notes.append(f"training figures skipped: {error}")
    else:
        paths.append(save_figure(plot_training_curves(metrics), directory / "training_curves.png"))
        paths.append(save_figure(plot_parameter_stats(metrics),
                                 directory / "parameter_stats.png"))
    return [str(path) for path in paths]


def format_comparison(result: dict[str, Any]) -> str:
    """Two lines: learned success with its interval vs each baseline, and the verdicts."""
    learned = result[LEARNED]
    low, high = learned["success_ci95"]
    head = f"{LEARNED} {learned['success_rate']:.1%} [{100 * low:.1f}, {100 * high:.1f}]"
    if not result["baselines"]:
        return f"{head}; no baselines"
    ranked = sorted(result["baselines"].items(), key=lambda item: -item[1]["success_rate"])
    scores = ", ".join(f"{name} {s['success_rate']:.1%}" for name, s in ranked)
    groups: dict[str, list[str]] = {}
    for name, _ in ranked:
        groups.setdefault(result["comparison"][name], []).append(name)
    verdicts = "; ".join(VERDICTS[verdict].format(names=" and ".join(names))
                         for verdict, names in groups.items())
    return (f"{head} vs {scores}\n"
            f"the {LEARNED} policy {verdicts} (95% Wilson intervals, "
            f"{result['episodes']} episodes each)")


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    """The command line; argparse exits with code 2 on a malformed one."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--run-dir", type=Path, default=None,
                        help="the training run's dir (omit it for a policy dir --checkpoint)")
    parser.add_argument("--num-uavs", type=positive_int, default=None,
                        help="swarm size, 1..64 (default: the trained one)")
    parser.add_argument("--episodes", type=positive_int, default=None,
                        help="episodes per policy (default: the config's train.eval_episodes)")
    parser.add_argument("--checkpoint", type=Path, default=None,
                        help="a checkpoint dir or 'best' (default: the run's latest), or "
                             "without --run-dir a policy dir written by uavdef_jax.export")
    parser.add_argument("--out", type=Path, default=None,
                        help=f"output dir (default: the run dir; for a policy dir "
                             f"{EVAL_ROOT}/<its name>)")
    parser.add_argument("--baselines", nargs="*", choices=sorted(POLICIES), default=None,
                        metavar="NAME", help=f"baselines to compare with, of {sorted(POLICIES)} "
                        f"(default: all; none if the flag has no names)")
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
        result = evaluate_run(args.run_dir, num_uavs=args.num_uavs, episodes=args.episodes,
                              seed=args.seed, checkpoint=args.checkpoint,
                              figures=not args.no_figures, baselines=args.baselines,
                              out_dir=args.out, num_devices=args.devices)
    except (ConfigError, CheckpointError, RunDirError, DeviceError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"checkpoint {result['checkpoint']} (trained with {result['train_num_uavs']} UAVs), "
          f"evaluated with {result['num_uavs']} UAVs, seed {result['seed']}")
    print(format_summary(LEARNED, result[LEARNED]))
    print(format_comparison(result))
    for note in result["notes"]:
        print(f"note: {note}", file=sys.stderr)
    print("wrote " + ", ".join(result["files"]))
    return 0


if __name__ == "__main__":
    sys.exit(main())
