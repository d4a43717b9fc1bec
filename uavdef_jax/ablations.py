"""Ablations of the design choices: each variant flips one choice of a base config.

    python -m uavdef_jax.ablations --out runs/ablations --seeds 0 1 2 \
        --total-env-steps 4480000 --episodes 2000 [--only base tanh_critic] [--no-progress]

Every variant trains all seeds at once (`train.py --seeds`) with the same
budget into `<out>/<variant>/`, and its best greedy policies are evaluated on
the same episodes (`sweep_eval`). A finished variant is not retrained, an
interrupted one resumes. Writes `<out>/ablations.json` and prints a Markdown
table with the mean over seeds, its 95% t interval and the pooled Wilson
interval.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from uavdef_jax.config import ConfigError, load_config
from uavdef_jax.evaluation.report import positive_int, write_json
from uavdef_jax.sweep_eval import evaluate_sweep
from uavdef_jax.training.checkpoint import CheckpointError, latest_checkpoint, read_meta
from uavdef_jax.training.runner import RunDirError, chunk_sizes, run_training, seed_run_dir

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "default.yaml"
ABLATIONS_FILE = "ablations.json"

# variant -> (what it changes, the overrides that make it from the base config)
VARIANTS: dict[str, tuple[str, tuple[str, ...]]] = {
    "base": ("configs/default.yaml as it is", ()),
    "prioritised_replay": ("prioritised replay (alpha 0.6, beta 0.4->1) instead of uniform",
                           ("replay.kind=prioritised",)),
    "staging_filter": ("prioritised replay and the paper's staging filter (keep 50% by "
                       "absolute TD error)",
                       ("replay.kind=prioritised", "replay.staging=true")),
    "tanh_critic": ("the paper's tanh critic output instead of linear",
                    ("agent.critic_output=tanh",)),
    "small_tau": ("targets tracked every update with tau 0.005 instead of k 0.2 every 10",
                  ("agent.target_sliding_factor=0.995", "agent.target_update_period=1")),
    "raw_observation": ("the networks read the observation alone, without its body-frame "
                        "geometry", ("agent.observation_features=raw",)),
    "egocentric_obs": ("the env's egocentric observation, read as it is, instead of the "
                       "paper's with its body-frame geometry",
                       ("env.params.observation_mode=egocentric",
                        "agent.observation_features=raw")),
    "rmsprop": ("the paper's RMSProp instead of Adam", ("agent.optimizer=rmsprop",)),
    "one_step_returns": ("1-step TD targets instead of 3-step", ("agent.n_step=1",)),
    "no_layer_norm": ("no LayerNorm in the critic", ("agent.critic_layer_norm=false",)),
    "one_noise_scale": ("every env slot explores with the mean scale 0.425 instead of its own "
                        "in [0.05, 0.8]",
                        ("agent.noise_sigma_min=0.425", "agent.noise_sigma_max=0.425")),
    "white_noise": ("uncorrelated exploration noise instead of AR(1) with rho 0.9",
                    ("agent.noise_correlation=0.0",)),
    "no_preactivation_penalty": ("no penalty on the actor's pre-tanh output (it saturates)",
                                 ("agent.actor_preactivation_penalty=0.0",)),
    "neighbour_critic": ("the critic also reads the actions its neighbours took (a centralised "
                         "critic of the UAV and its 3 nearest)",
                         ("agent.critic_neighbour_actions=true",)),
    "plain_ddpg": ("plain DDPG: one critic, actor every update, no target smoothing, "
                   "no policy average",
                   ("agent.twin_critics=false", "agent.policy_delay=1",
                    "agent.target_noise_sigma=0.0", "agent.policy_average=0.0")),
}


def _finished(run_dir: Path, seeds: Sequence[int], num_chunks: int) -> bool:
    for seed in seeds:
        path = latest_checkpoint(seed_run_dir(run_dir, seed))
        if path is None or read_meta(path).get("chunks") != num_chunks:
            return False
    return True


def run_variant(name: str, out: Path, seeds: Sequence[int], total_env_steps: int,
                episodes: int, base_config: Path = DEFAULT_CONFIG,
                progress: bool = True) -> dict[str, Any]:
    """Train (or finish) one variant over `seeds` and evaluate it at the base swarm size."""
    _, overrides = VARIANTS[name]
    config = load_config(base_config, [*overrides, f"train.total_env_steps={total_env_steps}"])
    run_dir = out / name
    resume = (seed_run_dir(run_dir, seeds[0]) / "config.yaml").exists()
    if not _finished(run_dir, seeds, len(chunk_sizes(config))):
        run_training(config, run_dir, resume=resume, progress=progress, seeds=seeds)
    result = evaluate_sweep(run_dir, [config.env.num_uavs], episodes, baselines=[])
    return result["sizes"][str(config.env.num_uavs)]


def format_table(results: dict[str, dict[str, Any]]) -> str:
    """Markdown: variant, change, mean success over seeds [t interval], per seed, pooled."""
    lines = ["| variant | change | success, mean over seeds | 95% t interval | per seed | "
             "pooled 95% Wilson | crash rate |", "|---|---|---|---|---|---|---|"]
    for name, s in results.items():
        low, high = s["t_ci95"]
        pooled_low, pooled_high = s["pooled"]["success_ci95"]
        per_seed = ", ".join(f"{v['success_rate']:.1%}" for v in s["seeds"].values())
        lines.append(f"| {name} | {VARIANTS[name][0]} | {s['mean_success']:.1%} | "
                     f"[{low:.1%}, {high:.1%}] | {per_seed} | "
                     f"[{pooled_low:.1%}, {pooled_high:.1%}] | {s['mean_crash_rate']:.2%} |")
    return "\n".join(lines)


def _earlier_results(path: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Variants already in `path` from a run with the same seeds, budget and episodes."""
    if not path.exists():
        return {}
    earlier = json.loads(path.read_text())
    same = (earlier.get("seeds") == args.seeds and earlier.get("episodes") == args.episodes
            and earlier.get("total_env_steps") == args.total_env_steps)
    return dict(earlier.get("variants", {})) if same else {}


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/ablations"))
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="the base config")
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--total-env-steps", type=positive_int, default=4_480_000)
    parser.add_argument("--episodes", type=positive_int, default=2000,
                        help="evaluation episodes per seed")
    parser.add_argument("--only", nargs="+", choices=list(VARIANTS), default=list(VARIANTS),
                        metavar="VARIANT", help=f"variants to run, of {list(VARIANTS)}")
    parser.add_argument("--no-progress", action="store_true")
    return parser.parse_args(argv)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI: 0 on success, 2 (with the reason on stderr) on bad input."""
    args = parse_args(argv)
    results_path = args.out / ABLATIONS_FILE
    results: dict[str, Any] = _earlier_results(results_path, args)
    try:
        for name in args.only:
            results[name] = run_variant(name, args.out, args.seeds, args.total_env_steps,
                                        args.episodes, args.config, not args.no_progress)
            write_json(results_path, {"seeds": args.seeds, "episodes": args.episodes,
                                      "total_env_steps": args.total_env_steps,
                                      "variants": results})
    except (ConfigError, CheckpointError, RunDirError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(format_table(results))
    print(f"wrote {results_path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
