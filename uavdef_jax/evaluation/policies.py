"""Trained policies: loaded from a run dir, one of its checkpoints or an exported policy dir.

`load_run_policy` reads a training run's checkpoint, `load_policy` a policy dir
written by `uavdef_jax.export`, and `load_evaluated_policy` picks between them as
`python -m uavdef_jax.evaluate` does. A `LoadedPolicy` acts through its
`GreedyPolicy`, whose actor parameters are an argument of the rollout (see
`uavdef_jax.evaluation.rollouts`), so evaluating several checkpoints or seeds of
one config compiles the rollout once.
"""

from __future__ import annotations

import dataclasses
import hashlib
import warnings
from pathlib import Path
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uavdef_jax.agents.ddpg import DDPG, Params, make_ddpg
from uavdef_jax.agents.networks import Actor
from uavdef_jax.config import Config, EnvConfig, load_config
from uavdef_jax.env.params import EnvParams
from uavdef_jax.rundir import (
    CONFIG_FILE,
    POLICY_DIR,
    RunDirError,
    is_policy_dir,
    load_run_config,
)
from uavdef_jax.scenarios import get_scenario
from uavdef_jax.training.checkpoint import (
    BEST,
    CheckpointError,
    read_meta,
    resolve_checkpoint,
    restore_policy,
)

# The key of config.yaml's checksum in an exported policy's `meta["checksums"]`, beside
# the actor's array checksums ("policy").
CONFIG_CHECKSUM = CONFIG_FILE
SHOWN_DIGITS = 16  # of a sha256 in a message


class UncheckedPolicyWarning(UserWarning):
    """A policy dir exported before config checksums: its config.yaml cannot be checked."""


def config_checksum(data: bytes) -> str:
    """The sha256 (64 hex digits) of config.yaml's bytes as exported."""
    return hashlib.sha256(data).hexdigest()


def check_policy_config(path: Path, meta: dict[str, Any]) -> None:
    """Check that policy dir `path`'s config.yaml is the one exported with its actor.

    Its sha256 must equal `meta["checksums"]["config.yaml"]` (written by the export).
    A policy dir exported without it loads with an `UncheckedPolicyWarning`.

    Raises CheckpointError if config.yaml was changed after the export.
    """
    saved = meta.get("checksums", {}).get(CONFIG_CHECKSUM)
    if saved is None:
        warnings.warn(UncheckedPolicyWarning(
            f"policy dir {str(path)!r} was exported without the checksum of its "
            f"{CONFIG_FILE}, so a {CONFIG_FILE} edited since cannot be noticed; re-export it "
            f"from its run (uavdef-export) to have it checked"), stacklevel=3)
        return
    found = config_checksum((path / CONFIG_FILE).read_bytes())
    if found != saved:
        raise CheckpointError(
            f"{CONFIG_FILE} of policy dir {str(path)!r} does not match the one exported with "
            f"its actor (checksum {found[:SHOWN_DIGITS]}..., exported "
            f"{saved[:SHOWN_DIGITS]}...): it was edited after export; re-export the policy")


@dataclasses.dataclass(frozen=True)
class GreedyPolicy:
    """The learned actor without exploration noise, a parametric policy
    `policy(key, obs [N, D], env_params, actor_params) -> action [N, 2]` (units/s^2).

    Only the network is static (a flax module, compared by value); the actor
    parameters are passed per call, as `policy_params` of `run_episodes` and
    `record_episode`.
    """

    actor: Actor

    def __call__(self, key: jax.Array, obs: jax.Array, env_params: EnvParams,
                 actor_params: Params) -> jax.Array:
        del key, env_params
        return self.actor.apply(actor_params, obs)


class LoadedPolicy(NamedTuple):
    """A trained actor ready to act (`greedy` with `actor_params`) and its origin."""

    config: Config  # the config it was trained with
    agent: DDPG  # the networks of `config.agent`, bound to the trained action bounds
    actor_params: Params
    checkpoint: Path  # the orbax checkpoint dir the actor was restored from
    meta: dict[str, Any]  # that checkpoint's metadata (`chunks`, ...)
    source: Path  # the run dir or policy dir; its metrics.csv holds the training curves

    @property
    def greedy(self) -> GreedyPolicy:
        """The greedy policy of this actor; call it (or roll it out) with `actor_params`."""
        return GreedyPolicy(self.agent.actor)


# What a trained actor needs of the env it plays: the observation it reads and its bounds.
POLICY_FIELDS = ("observation_mode", "num_neighbours", "accel_tangential_max",
                 "accel_normal_max")


def evaluation_params(env_config: EnvConfig, scenario: str | None = None,
                      num_uavs: int | None = None) -> EnvParams:
    """The env a trained policy is evaluated in: its training env or, with `scenario`, a
    registered scenario; at `num_uavs` UAVs (default: that env's own swarm size).

    Raises:
        ValueError: an unknown scenario, or one whose observation or action bounds
            (`POLICY_FIELDS`) differ from those the policy was trained with.
    """
    if scenario is None:
        return env_config.make_params(num_uavs)
    trained = env_config.make_params()
    params = get_scenario(scenario).make_params(num_uavs)
    differ = [f"{name} {getattr(trained, name)!r} (trained) vs {getattr(params, name)!r}"
              for name in POLICY_FIELDS if getattr(trained, name) != getattr(params, name)]
    if differ:
        raise ValueError(f"the policy cannot play scenario {scenario!r}: "
                         f"{'; '.join(differ)}")
    return params


def restore_actor(agent: DDPG, params: EnvParams, path: Path) -> Params:
    """The actor parameters of checkpoint `path`, checked against `agent`'s shapes.

    Raises CheckpointError if the checkpoint is partial or its actor has other shapes.
    """
    template = jax.eval_shape(agent.actor.init, jax.random.key(0),
                              jnp.zeros((params.observation_dim,), jnp.float32))
    return restore_policy(path, template)


def _load(config: Config, source: Path, path: Path, meta: dict[str, Any]) -> LoadedPolicy:
    params = config.env.make_params()
    agent = make_ddpg(config.agent, (params.accel_tangential_max, params.accel_normal_max),
                      num_neighbours=params.num_neighbours)
    actor_params = restore_actor(agent, params, path)
    return LoadedPolicy(config, agent, actor_params, path, meta, source)


def load_policy(path: str | Path) -> LoadedPolicy:
    """The policy of a self-contained policy dir written by `uavdef_jax.export`.

    `path` holds `config.yaml` and `policy/` (an orbax checkpoint with the
    actor parameters and its metadata). The actor maps observations [..., 34]
    to actions [..., 2] in units/s^2 at any swarm size. Its config.yaml must be
    the one exported (`check_policy_config`; a policy dir exported without that
    checksum loads with an `UncheckedPolicyWarning`).

    Raises:
        CheckpointError: `path` is not a policy dir, its config.yaml was edited after
            the export, or its policy is partial, corrupt or does not fit its config.
        ConfigError: its config.yaml is invalid.
    """
    path = Path(path)
    missing = [name for name in (CONFIG_FILE, POLICY_DIR) if not (path / name).exists()]
    if not path.is_dir() or missing:
        found = "does not exist" if not path.is_dir() else f"lacks {missing}"
        raise CheckpointError(f"{str(path)!r} is not a policy dir written by `python -m "
                              f"uavdef_jax.export` (config.yaml and policy/): it {found}")
    meta = read_meta(path / POLICY_DIR)
    check_policy_config(path, meta)
    return _load(load_config(path / CONFIG_FILE), path, path / POLICY_DIR, meta)


def load_run_policy(run_dir: str | Path, checkpoint: str | Path | None = None) -> LoadedPolicy:
    """The policy of a training run: `checkpoint` (a dir, or ``"best"``), by default the latest.

    Raises:
        RunDirError, ConfigError: no usable run in `run_dir`.
        CheckpointError: no, partial or incompatible checkpoint.
    """
    run_dir = Path(run_dir)
    config = load_run_config(run_dir)
    path = resolve_checkpoint(run_dir, checkpoint)
    return _load(config, run_dir, path, read_meta(path))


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


def load_policy_or_best(path: str | Path) -> LoadedPolicy:
    """The policy of a policy dir (`uavdef_jax.export`), or a run dir's best policy.

    Raises RunDirError, ConfigError or CheckpointError when `path` holds no usable policy.
    """
    return load_policy(path) if is_policy_dir(path) else load_run_policy(path, BEST)
