"""Training configuration: frozen, typed dataclasses loaded from YAML.

A config file has four sections, each a dataclass below: `env`, `agent`,
`replay` and `train`. Every key is checked: an unknown key, a wrong type or an
out-of-range value raises `ConfigError` naming it (``agent.gamma``). Overrides
use dotted paths, ``--set agent.gamma=0.95``; values are parsed as YAML.
"""

from __future__ import annotations

import dataclasses
import functools
import typing
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import yaml
from flax.core import FrozenDict

from uavdef_jax.checks import (
    INT32_MAX,
    check_seed,
    float32_problem,
    parse_number,
    short_repr,
    tree_problem,
)
from uavdef_jax.env.environment import make_params
from uavdef_jax.env.params import EnvParams, convert_overrides
from uavdef_jax.env.randomize import ScenarioChoice, check_corners, parse_randomization
from uavdef_jax.files import write_text_atomically
from uavdef_jax.scenarios import get_scenario


class ConfigError(ValueError):
    """A config file, key or value is invalid; the message names it."""


class LearningBudgetWarning(UserWarning):
    """A valid config whose learning budget is unlikely to learn; the message names the fix."""


# No run in docs/tuning.md passed 61% greedy success within its first 2400 updates (the
# pursuit heuristic wins 70%): a run with fewer updates than this cannot learn the task.
MIN_UPDATES = 2000
# The evaluated policy average should span at most this fraction of the run's updates.
MAX_AVERAGE_SPAN = 0.25
# How far the replay ratio that runs may be from the one asked for, relatively.
REPLAY_RATIO_TOLERANCE = 0.25


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The simulator: swarm size and any `EnvParams` overrides (MODEL.md defaults).

    scenario: a registered scenario (`uavdef_jax.scenarios`), or "" for MODEL.md's
        model; its overrides come first, `params` on top. With a scenario,
        `num_uavs` is the scenario's (a config that gives another is refused).
    randomize: domain randomisation (`uavdef_jax.env.randomize`): traced `EnvParams`
        fields mapped to ``{uniform: [low, high]}`` or ``{choice: [values]}``; every
        training env slot draws its own values at every reset, on top of the params
        above (empty: every slot runs those params).
    """

    num_uavs: int = 5
    params: Mapping[str, Any] = dataclasses.field(default_factory=FrozenDict)
    scenario: str = ""
    randomize: Mapping[str, Any] = dataclasses.field(default_factory=FrozenDict)

    def make_params(self, num_uavs: int | None = None) -> EnvParams:
        """Validated `EnvParams` (optionally for another swarm size, as in evaluation)."""
        size = self.num_uavs if num_uavs is None else num_uavs
        if self.scenario:
            return get_scenario(self.scenario).make_params(size, **dict(self.params))
        return make_params(size, **dict(self.params))


@dataclasses.dataclass(frozen=True)
class AgentConfig:
    """The learner: one actor and one critic shared by all UAVs (MODEL.md).

    kind: ``ddpg`` (DDPG with TD3's options, off-policy from a replay buffer; the
        fields from `actor_output` to `policy_average` below) or ``ppo`` (on-policy,
        `uavdef_jax.agents.ppo`; the fields from `critic_input` on, and actor_hidden,
        critic_hidden, actor_output, observation_features, optimizer, actor_lr,
        critic_lr, gamma, reward_scale, max_grad_norm and lr_final_fraction). A PPO
        run's rollout is `train.steps_per_iteration` cycles of every env slot, and it
        ignores the `replay` section.

    actor_hidden / critic_hidden: hidden layer widths (ReLU).
    actor_output: how the actor's output u becomes an action within the
        bounds: ``tanh`` (the paper's) or ``clip`` (clip(u, -1, 1), trained
        through inverted gradients, `agents.bounded_action`, so that
        bang-bang actions are reachable and never lock).
    critic_output: ``tanh`` (the paper's bounded Q) or ``linear``.
    observation_features: what both networks read: ``raw`` (the observation)
        or ``body_frame`` (the observation followed by its relative geometry
        rotated into each UAV's heading frame, `agents.body_frame_features`;
        needs the env's "paper" observation).
    optimizer: ``rmsprop`` (the paper's), ``adam`` or ``sgd``; lr per network.
    gamma: discount per 0.1 s cycle.
    target_sliding_factor: k in theta_T <- k theta_T + (1 - k) theta_E.
    target_update_period: gradient updates between two target updates.
    noise_sigma_min / noise_sigma_max: exploration noise std, in units of the
        action bounds: env slot e of E explores with its own fixed scale, spread
        evenly over [min, max] (slot 0 at min, slot E-1 at max; max alone with
        one slot), so every number of slots sees the same mix of scales.
    noise_final_fraction: every slot's scale decays linearly over training
        (global progress, the fraction of the run's env steps done) to this
        fraction of itself (1: constant).
    noise_correlation: rho of the exploration noise, an AR(1) process per UAV
        and action component with unit variance, eps_t = rho eps_{t-1} +
        sqrt(1 - rho^2) N(0, 1), in [0, 1): 0 is white noise; rho keeps a
        push for about 1 / (1 - rho) cycles (0.9: one second), so that
        sustained manoeuvres such as braking get explored.
    n_step: the TD target bootstraps after n env steps, summing the n
        discounted rewards between; it stops at the episode's end (no
        bootstrap after a termination, a bootstrap from the pre-reset
        observation after a timeout).
    critic_layer_norm: LayerNorm before every hidden ReLU of the critic.
    critic_bins / critic_v_min / critic_v_max: with critic_bins > 0 the critic
        is a histogram over Q on [v_min, v_max] (in scaled-reward units) trained
        by cross-entropy to HL-Gauss labels of the TD target (a distributional
        critic by classification); 0: regression on Q.
    reward_scale: rewards are multiplied by this in the TD target.
    max_grad_norm: global gradient-norm clip (0 disables it).
    lr_final_fraction: both learning rates decay linearly over the run's
        updates to this fraction of their initial value (1: constant).
    twin_critics: learn two critics and bootstrap from the smaller target Q
        (clipped double Q, TD3); the actor follows the first critic.
    policy_delay: critic updates per actor update (1: the paper's, every update).
    target_noise_sigma / target_noise_clip: std and clip of the Gaussian noise
        added to the target action in the TD target (target policy smoothing,
        TD3), in units of the action bounds; 0 disables it.
    actor_preactivation_penalty: c in the actor loss -Q + c mean(u^2), u the
        pre-tanh output (0: none). Without it the tanh saturates: the actions
        lock at a bound (for example full throttle for whole episodes) where
        the policy gradient through the tanh vanishes.
    critic_neighbour_actions: the critic also reads the actions that the UAV's
        neighbours (its observation's neighbour slots) took in the same step,
        Q(o_i, a_i, a_neighbours), a centralised critic for decentralised actors;
        its TD target reads the target actor's actions at the neighbours' next
        observations, which every transition then stores (k * obs_dim more
        floats: 2.5 times the replay buffer's memory for the paper's k = 3).
        Needs the "paper" observation.
    policy_average: decay d of the exponential moving average of the actor
        that is evaluated and saved as the policy, theta_bar <- d_t theta_bar +
        (1 - d_t) theta after update t, with d_t = min(d, (1 + t) / (10 + t))
        so that the random initial weights are forgotten early (0: the online
        actor itself).
    critic_input: PPO's critic, ``own`` (IPPO: V of each UAV's own observation) or
        ``team`` (MAPPO: V of its observation and the mean of an embedding of each
        team-mate's, `agents.ppo.TeamCritic`, the same for any swarm size).
    team_embedding: width of a team-mate's embedding in the team critic.
    gae_lambda: lambda of generalised advantage estimation.
    clip_range: epsilon of PPO's clipped surrogate (the ratio kept in [1 - eps, 1 + eps]).
    entropy_coef / value_coef: weights of the entropy bonus and of the value loss.
    ppo_epochs / ppo_minibatches: passes over each rollout, and the minibatches of a
        pass (of num_envs * steps_per_iteration / ppo_minibatches team steps each).
    log_std_init: the initial log std of the policy's Gaussian over the actor's output
        (units of the action bounds; learned, state-independent).
    """

    kind: Literal["ddpg", "ppo"] = "ddpg"
    actor_hidden: tuple[int, ...] = (100, 100, 300, 100, 10)
    critic_hidden: tuple[int, ...] = (100, 300, 100, 10)
    actor_output: Literal["tanh", "clip"] = "tanh"
    critic_output: Literal["tanh", "linear"] = "tanh"
    observation_features: Literal["raw", "body_frame"] = "raw"
    optimizer: Literal["rmsprop", "adam", "sgd"] = "rmsprop"
    actor_lr: float = 1e-4
    critic_lr: float = 1e-3
    gamma: float = 0.99
    target_sliding_factor: float = 0.2
    target_update_period: int = 10
    noise_sigma_min: float = 0.75
    noise_sigma_max: float = 0.75
    noise_final_fraction: float = 0.78
    noise_correlation: float = 0.0
    n_step: int = 1
    critic_layer_norm: bool = False
    critic_bins: int = 0
    critic_v_min: float = -2.0
    critic_v_max: float = 2.0
    reward_scale: float = 1.0
    max_grad_norm: float = 0.0
    lr_final_fraction: float = 1.0
    twin_critics: bool = False
    policy_delay: int = 1
    target_noise_sigma: float = 0.0
    target_noise_clip: float = 0.5
    actor_preactivation_penalty: float = 0.0
    critic_neighbour_actions: bool = False
    policy_average: float = 0.0
    critic_input: Literal["own", "team"] = "own"
    team_embedding: int = 64
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    entropy_coef: float = 0.0
    value_coef: float = 0.5
    ppo_epochs: int = 4
    ppo_minibatches: int = 4
    log_std_init: float = -0.5


# The fields `agent.kind` and PPO's own, added after DDPG's (runs saved before them hold none).
PPO_FIELDS = ("kind", "critic_input", "team_embedding", "gae_lambda", "clip_range",
              "entropy_coef", "value_coef", "ppo_epochs", "ppo_minibatches", "log_std_init")


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """Experience replay (MODEL.md, Algorithm 1).

    kind: ``prioritised`` (sum tree) or ``uniform``.
    capacity: transitions held (one per UAV per env step).
    batch_size: transitions per gradient update.
    alpha, mu, b: P(i) = (mu p_i^alpha + b) / sum_j (mu p_j^alpha + b).
    beta_start / beta_end: importance-sampling exponent, annealed linearly over training.
    priority_eps: priorities are |TD| + priority_eps.
    staging: run the paper's staging filter on each iteration's transitions.
    staging_keep_fraction: fraction of staged transitions kept (by priority, without replacement).
    """

    kind: Literal["prioritised", "uniform"] = "prioritised"
    capacity: int = 2**18
    batch_size: int = 256
    alpha: float = 0.6
    mu: float = 1.0
    b: float = 0.0
    beta_start: float = 0.4
    beta_end: float = 1.0
    priority_eps: float = 1e-3
    staging: bool = True
    staging_keep_fraction: float = 0.5


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """The training loop and its bookkeeping.

    num_envs: episodes simulated in parallel.
    total_env_steps: env steps summed over all env slots (each holds num_uavs agents).
    steps_per_iteration: env steps per slot collected before each round of updates.
    replay_ratio: the learning budget, gradient samples (updates x
        replay.batch_size) per agent step collected once learning has started
        (0: no learning). It fixes the run's number of updates whatever
        `num_envs`: an iteration does `updates_per_iteration` updates, or one
        update every `iterations_per_update` iterations (see `Config`).
    warmup_env_steps: env steps collected before the first update.
    num_chunks: compiled calls of the CLI runner the run is split into, each writing one
        metrics row (and a greedy evaluation); ceil(iterations / num_chunks) iterations each.
    checkpoint_every_chunks: a checkpoint every this many chunks (and at the end).
    keep_checkpoints: the newest checkpoints kept per run (each holds the whole
        replay buffer); a resume may change it (`STORAGE_FIELDS`).
    seed: the run's PRNG seed.
    eval_episodes: greedy episodes of the evaluation that follows `make train`.
    greedy_eval_episodes: greedy (noise-free) episodes played after every
        `greedy_eval_every_chunks` chunks to log `greedy_success_rate` and keep
        the best policy in `<run_dir>/best_policy` (0 disables).
    greedy_eval_every_chunks: chunks between two greedy evaluations.
    num_devices: devices the run is data-parallel over (`uavdef_jax.training.sharding`):
        each holds num_envs / num_devices env slots and replay.capacity / num_devices
        transitions, samples replay.batch_size / num_devices of them per update, and the
        gradients are averaged over the devices (PPO: each takes num_envs / num_devices
        env slots of every rollout and batch / num_devices team steps of every
        minibatch). 1: the plain one-device program.
    """

    num_envs: int = 64
    total_env_steps: int = 1_000_000
    steps_per_iteration: int = 1
    replay_ratio: float = 0.8
    warmup_env_steps: int = 10_000
    num_chunks: int = 40
    checkpoint_every_chunks: int = 10
    keep_checkpoints: int = 2
    seed: int = 0
    eval_episodes: int = 2048
    greedy_eval_episodes: int = 256
    greedy_eval_every_chunks: int = 1
    num_devices: int = 1


@dataclasses.dataclass(frozen=True)
class Config:
    """A whole training run."""

    env: EnvConfig = dataclasses.field(default_factory=EnvConfig)
    agent: AgentConfig = dataclasses.field(default_factory=AgentConfig)
    replay: ReplayConfig = dataclasses.field(default_factory=ReplayConfig)
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)

    @property
    def num_iterations(self) -> int:
        """Iterations of the fused program (rounded down to whole iterations)."""
        return self.train.total_env_steps // (self.train.num_envs * self.train.steps_per_iteration)

    @property
    def on_policy(self) -> bool:
        """Whether the learner is PPO (no replay buffer, no warm-up, a fixed number of
        updates per rollout)."""
        return self.agent.kind == "ppo"

    @property
    def warmup_iterations(self) -> int:
        """Iterations that only collect, before the first gradient update (0 for PPO)."""
        if self.on_policy:
            return 0
        per_iteration = self.train.num_envs * self.train.steps_per_iteration
        return -(-self.train.warmup_env_steps // per_iteration)

    @property
    def updates_per_round(self) -> float:
        """Gradient updates per iteration that `replay_ratio` asks for (may be < 1)."""
        return (self.train.replay_ratio * self.transitions_per_iteration
                / self.replay.batch_size)

    @property
    def updates_per_iteration(self) -> int:
        """Updates in an iteration that learns: round(updates_per_round), at least 1 (0 if
        none); PPO's ppo_epochs * ppo_minibatches."""
        if self.on_policy:
            return self.agent.ppo_epochs * self.agent.ppo_minibatches
        if self.train.replay_ratio == 0:
            return 0
        return max(round(self.updates_per_round), 1)

    @property
    def iterations_per_update(self) -> int:
        """Iterations between two learning iterations: 1, or round(1 / updates_per_round)."""
        if self.on_policy:
            return 1
        wanted = self.updates_per_round
        if wanted == 0 or wanted >= 1:
            return 1
        return round(1 / wanted)

    @property
    def learning_iterations(self) -> int:
        """Iterations that run updates: every `iterations_per_update`-th after the warm-up."""
        learning = max(self.num_iterations - self.warmup_iterations, 0)
        return -(-learning // self.iterations_per_update)

    @property
    def num_updates(self) -> int:
        """Gradient updates of the whole run (after the warm-up)."""
        return self.learning_iterations * self.updates_per_iteration

    def updates_before(self, iteration: int) -> int:
        """Gradient updates done before iteration `iteration` (0-based) starts."""
        learned = max(min(iteration, self.num_iterations) - self.warmup_iterations, 0)
        return -(-learned // self.iterations_per_update) * self.updates_per_iteration

    @property
    def effective_replay_ratio(self) -> float:
        """Gradient samples per agent step collected after the warm-up, as run."""
        return (self.updates_per_iteration * self.replay.batch_size
                / (self.iterations_per_update * self.transitions_per_iteration))

    @property
    def transitions_per_iteration(self) -> int:
        """Transitions an iteration collects (before the staging filter)."""
        return self.train.num_envs * self.train.steps_per_iteration * self.env.num_uavs

    @property
    def transitions_added_per_iteration(self) -> int:
        """Transitions an iteration writes to the replay buffer."""
        if not self.replay.staging:
            return self.transitions_per_iteration
        return max(1, round(self.replay.staging_keep_fraction * self.transitions_per_iteration))


# Fields that say how a run is stored, not what it computes: a resume may change them,
# and they take no part in comparing a run's config with the one it was saved with.
STORAGE_FIELDS = ("train.keep_checkpoints",)
# Fields added after runs were saved without them, with the default that computes what
# those runs computed: left out of the comparison at that default, so the runs still resume.
LATER_FIELDS = {"env.scenario": "", "env.randomize": {},
                **{f"agent.{name}": getattr(AgentConfig(), name) for name in PPO_FIELDS}}

SECTIONS = {"env": EnvConfig, "agent": AgentConfig, "replay": ReplayConfig, "train": TrainConfig}

_POSITIVE = {
    "agent.actor_lr", "agent.critic_lr", "agent.target_update_period", "agent.reward_scale",
    "agent.policy_delay", "agent.n_step", "agent.team_embedding", "agent.ppo_epochs",
    "agent.ppo_minibatches",
    "replay.capacity", "replay.batch_size", "replay.mu", "replay.priority_eps",
    "train.num_envs", "train.total_env_steps", "train.steps_per_iteration",
    "train.num_chunks", "train.checkpoint_every_chunks", "train.keep_checkpoints",
    "train.eval_episodes",
    "train.greedy_eval_every_chunks", "train.num_devices",
    "env.num_uavs",
}
_NON_NEGATIVE = {
    "agent.noise_sigma_max", "agent.noise_sigma_min", "agent.critic_bins",
    "agent.max_grad_norm", "replay.alpha", "agent.clip_range", "agent.entropy_coef",
    "agent.value_coef",
    "agent.target_noise_sigma", "agent.target_noise_clip", "agent.actor_preactivation_penalty",
    "replay.b", "replay.beta_start", "replay.beta_end", "train.replay_ratio",
    "train.warmup_env_steps", "train.greedy_eval_episodes",
}
_UNIT_INTERVAL = {"agent.gamma", "agent.target_sliding_factor", "agent.noise_final_fraction",
                  "agent.lr_final_fraction", "agent.policy_average", "agent.gae_lambda",
                  "replay.beta_start", "replay.beta_end"}
# (2048, 256) the most episodes an evaluation plays, in one batch (the paper's plays 10000)
MAX_EPISODES = 2**24
# The largest value of each integer field (the default in brackets): far beyond any run,
# and within int32 where the value is an array dimension or meets an int32 counter.
_MAXIMUM = {
    # (100-300) a 65536 x 65536 float32 layer alone is 16 GiB
    "agent.actor_hidden": 2**16, "agent.critic_hidden": 2**16,
    # (10, 1) compared with the int32 count of updates (the period is traced as int32)
    "agent.target_update_period": INT32_MAX, "agent.policy_delay": INT32_MAX,
    # (1) the train state holds the last n steps of every env slot; an episode is 400 cycles
    "agent.n_step": 1000,
    "agent.critic_bins": 2**12,  # (0; 51 in docs/tuning.md) the critic's output width
    "agent.team_embedding": 2**16,  # (64) a layer's width, as the hidden widths
    # (4, 4) PPO's gradient steps per rollout, compared with the int32 update count
    "agent.ppo_epochs": 2**16, "agent.ppo_minibatches": 2**16,
    # (2**20) about 320 bytes a transition: 2**30 is 340 GB; the sum tree's 2 * 2**30
    # nodes are the most that int32 indices reach
    "replay.capacity": 2**30,
    "replay.batch_size": 2**20,  # (256) transitions per gradient update
    "train.num_envs": 2**20,  # (4096) env slots stepped in parallel
    # (1e6-5e8) 2**50 env steps take 3.5 years at 10 million env steps per second
    "train.total_env_steps": 2**50, "train.warmup_env_steps": 2**50,
    "train.steps_per_iteration": 2**16,  # (1) the steps of one scan between updates
    # (40, 10, 1) a metrics row (and maybe a checkpoint) per chunk
    "train.num_chunks": 2**20, "train.checkpoint_every_chunks": 2**20,
    "train.greedy_eval_every_chunks": 2**20,
    "train.keep_checkpoints": 1000,  # (2) each holds the whole replay buffer
    "train.eval_episodes": MAX_EPISODES, "train.greedy_eval_episodes": MAX_EPISODES,
    "train.num_devices": 2**16,  # (1) the largest accelerator pods have some 10**4 chips
}
# A config or sweep file is a few kB (the largest shipped one 3.2 kB) of at most a few
# hundred values (132) nested a few levels (4).
MAX_FILE_BYTES = 2**18
MAX_TREE_VALUES = 5000
MAX_TREE_DEPTH = 20


def _check_type(name: str, value: Any, annotation: Any) -> Any:
    """`value` converted to `annotation` (int, float, bool, str, Literal, tuple[int, ...],
    the `EnvParams` overrides' Mapping); ConfigError naming `name` if it is not one."""
    origin = typing.get_origin(annotation)
    shown = short_repr(value)
    if origin is Literal:
        if isinstance(value, str) and value in typing.get_args(annotation):
            return value
        raise ConfigError(f"{name}={shown} is invalid: choose one of "
                          f"{list(typing.get_args(annotation))}")
    if origin is tuple:
        if not isinstance(value, Sequence) or isinstance(value, str) or not value:
            raise ConfigError(f"{name}={shown} is invalid: expected a non-empty list of integers")
        return tuple(_check_type(f"{name}[{i}]", v, int) for i, v in enumerate(value))
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}={shown} is invalid: expected true or false")
        return value
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}={shown} is invalid: expected an integer")
        return value
    if annotation is float:
        number = parse_number(value)
        if number is None:
            raise ConfigError(f"{name}={shown} is invalid: expected a number")
        problem = float32_problem(number)
        if problem:
            raise ConfigError(f"{name}={shown} is invalid: {problem}")
        return float(number)
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}={shown} is invalid: expected a string")
        return value
    if origin is Mapping:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name}={shown} is invalid: expected a mapping")
        try:
            if name == "env.randomize":
                return FrozenDict({field.name: field.spec()
                                   for field in parse_randomization(value)})
            return FrozenDict(convert_overrides(value))
        except ValueError as error:
            raise ConfigError(f"{name}: {error}") from None
    raise TypeError(f"unsupported config annotation {annotation!r} for {name}")


def _check_range(name: str, value: Any) -> None:
    if name == "train.seed":
        try:
            check_seed(value, name)
        except ValueError as error:
            raise ConfigError(str(error)) from None
    largest = max(value) if isinstance(value, tuple) else value
    if name in _MAXIMUM and largest > _MAXIMUM[name]:
        shown = short_repr(list(value) if isinstance(value, tuple) else value)
        raise ConfigError(f"{name}={shown} is invalid: must be <= {_MAXIMUM[name]}")
    if name in _POSITIVE and value <= 0:
        raise ConfigError(f"{name}={short_repr(value)} is invalid: must be > 0")
    if name in _NON_NEGATIVE and value < 0:
        raise ConfigError(f"{name}={short_repr(value)} is invalid: must be >= 0")
    if name in _UNIT_INTERVAL and not 0 <= value <= 1:
        raise ConfigError(f"{name}={short_repr(value)} is invalid: must be in [0, 1]")
    if name in ("agent.actor_hidden", "agent.critic_hidden") and min(value) < 1:
        raise ConfigError(f"{name}={short_repr(list(value))} is invalid: widths must be >= 1")
    if name == "agent.noise_correlation" and not 0 <= value < 1:
        raise ConfigError(f"{name}={short_repr(value)} is invalid: must be in [0, 1)")
    if name == "replay.staging_keep_fraction" and not 0 < value <= 1:
        raise ConfigError(f"{name}={short_repr(value)} is invalid: must be in (0, 1]")


def _unknown_names(given: Any, known: Sequence[str]) -> list[Any]:
    """The keys of `given` that are not in `known`, sorted (keys of any type: YAML's)."""
    return sorted((k for k in given if k not in known), key=repr)


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    """A section's field annotations, resolved once (`typing.get_type_hints` is slow)."""
    return typing.get_type_hints(cls)


def _build_section(section: str, cls: type, raw: Any) -> Any:
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"section {section!r} must be a mapping, got {short_repr(raw)}")
    hints = _type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = _unknown_names(raw, known)
    if unknown:
        named = [f"{section}.{k}" if isinstance(k, str) else k for k in unknown]
        raise ConfigError(f"unknown key(s) {short_repr(named, 200)}; "
                          f"known keys of {section!r}: {known}")
    values = {}
    for key, value in raw.items():
        name = f"{section}.{key}"
        values[key] = _check_type(name, value, hints[key])
        _check_range(name, values[key])
    return cls(**values)


def _check_randomization(env: EnvConfig, env_params: EnvParams) -> None:
    """`env.randomize` against the params it draws on top of: every corner valid, and
    no field both drawn and given in `env.params` (ValueError naming it)."""
    distributions = parse_randomization(env.randomize, env_params)
    drawn = [name for d in distributions
             for name in (d.fields if isinstance(d, ScenarioChoice) else (d.name,))]
    twice = [name for name in drawn if name in env.params]
    if twice:
        raise ValueError(f"env.params.{twice[0]} is drawn by env.randomize too; give it in "
                         f"one of the two")
    check_corners(env_params, distributions)


def _check_consistency(config: Config) -> Config:
    try:
        env_params = config.env.make_params()
        if config.env.randomize:
            _check_randomization(config.env, env_params)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"env: {error}") from None
    if config.num_iterations < 1:
        raise ConfigError(
            f"train.total_env_steps={config.train.total_env_steps} is invalid: it must be at "
            f"least num_envs * steps_per_iteration = "
            f"{config.train.num_envs * config.train.steps_per_iteration}")
    _check_int32_counts(config)
    agent = config.agent
    observation_mode = env_params.observation_mode
    if agent.observation_features == "body_frame" and observation_mode != "paper":
        raise ConfigError(
            f"agent.observation_features=body_frame is invalid with "
            f"env.params.observation_mode={observation_mode}: it reads the 'paper' "
            f"observation; use raw")
    if config.on_policy:
        return _check_on_policy(config)
    if config.warmup_iterations >= config.num_iterations and config.train.replay_ratio:
        raise ConfigError(
            f"train.warmup_env_steps={config.train.warmup_env_steps} is invalid: it leaves no "
            f"env steps for learning (total_env_steps={config.train.total_env_steps})")
    if agent.critic_neighbour_actions and observation_mode != "paper":
        raise ConfigError(
            f"agent.critic_neighbour_actions=true is invalid with "
            f"env.params.observation_mode={observation_mode}: it finds the neighbours in "
            f"the 'paper' observation; use false")
    if agent.critic_neighbour_actions and env_params.num_neighbours < 1:
        raise ConfigError(
            "agent.critic_neighbour_actions=true is invalid with env.params.num_neighbours=0: "
            "there are no neighbours to read; use false")
    if agent.critic_bins == 1:
        raise ConfigError("agent.critic_bins=1 is invalid: use 0 (regression) or at least 2")
    if agent.critic_bins and agent.critic_v_min >= agent.critic_v_max:
        raise ConfigError(f"agent.critic_v_min={agent.critic_v_min} is invalid: it must be "
                          f"below agent.critic_v_max={agent.critic_v_max}")
    if agent.critic_bins and agent.critic_output == "tanh":
        raise ConfigError("agent.critic_output=tanh is invalid with agent.critic_bins > 0: "
                          "a histogram critic has no output squashing; use linear")
    if agent.noise_sigma_min > agent.noise_sigma_max:
        raise ConfigError(f"agent.noise_sigma_min={agent.noise_sigma_min} is invalid: it "
                          f"exceeds agent.noise_sigma_max={agent.noise_sigma_max}")
    added = config.transitions_added_per_iteration
    if added > config.replay.capacity:
        raise ConfigError(
            f"replay.capacity={config.replay.capacity} is invalid: one iteration adds {added} "
            f"transitions (num_envs * steps_per_iteration * num_uavs, after staging)")
    warmup_transitions = config.warmup_iterations * added
    if config.train.replay_ratio and warmup_transitions < config.replay.batch_size:
        raise ConfigError(
            f"train.warmup_env_steps={config.train.warmup_env_steps} is invalid: the warm-up "
            f"adds {warmup_transitions} transitions, fewer than replay.batch_size="
            f"{config.replay.batch_size}")
    _check_divisible_by_devices(config)
    return config


def _check_on_policy(config: Config) -> Config:
    """The checks of a PPO config beyond those every config meets (it has no replay
    buffer, so none of those apply)."""
    agent, train = config.agent, config.train
    if agent.critic_neighbour_actions:
        raise ConfigError("agent.critic_neighbour_actions=true is invalid with agent.kind=ppo: "
                          "it is DDPG's critic; PPO's centralised critic is "
                          "agent.critic_input=team")
    team_steps = train.num_envs * train.steps_per_iteration
    if team_steps % agent.ppo_minibatches:
        raise ConfigError(
            f"agent.ppo_minibatches={agent.ppo_minibatches} is invalid: a rollout's "
            f"num_envs * steps_per_iteration = {team_steps} team steps do not split into "
            f"that many equal minibatches")
    _check_divisible_by_devices(config)
    return config


def _check_int32_counts(config: Config) -> None:
    """The run's counts that the program holds in int32 (the iteration, an iteration's
    transitions, the updates) must fit it; each field's own bound cannot see products."""
    train = config.train
    if config.num_iterations > INT32_MAX:
        raise ConfigError(
            f"train.total_env_steps={train.total_env_steps} is invalid: it makes "
            f"{config.num_iterations} iterations of num_envs * steps_per_iteration = "
            f"{train.num_envs * train.steps_per_iteration} env steps, more than the int32 "
            f"iteration counter holds ({INT32_MAX})")
    if config.transitions_per_iteration > INT32_MAX:
        raise ConfigError(
            f"train.num_envs={train.num_envs} is invalid: an iteration collects num_envs * "
            f"steps_per_iteration * num_uavs = {config.transitions_per_iteration} "
            f"transitions, more than an int32 count holds ({INT32_MAX})")
    if config.num_updates > INT32_MAX:
        raise ConfigError(
            f"train.replay_ratio={train.replay_ratio} is invalid: the run would do "
            f"{config.num_updates} gradient updates, more than the int32 update count holds "
            f"({INT32_MAX})")


def _device_shares(config: Config) -> dict[str, int]:
    """The sizes a sharded run splits evenly over its devices, by config name."""
    train = config.train
    if config.on_policy:
        return {"train.num_envs": train.num_envs,
                "a minibatch's team steps (num_envs * steps_per_iteration / "
                "agent.ppo_minibatches)":
                    train.num_envs * train.steps_per_iteration // config.agent.ppo_minibatches}
    shares = {"train.num_envs": train.num_envs, "replay.capacity": config.replay.capacity,
              "replay.batch_size": config.replay.batch_size}
    if config.replay.staging:
        shares["the transitions kept by the staging filter per iteration"] = (
            config.transitions_added_per_iteration)
    return shares


def _check_divisible_by_devices(config: Config) -> None:
    """Every per-device share of a sharded run must be whole."""
    devices = config.train.num_devices
    for name, value in _device_shares(config).items():
        if value % devices:
            raise ConfigError(f"train.num_devices={devices} is invalid: {name}={value} is not "
                              f"a multiple of it (every device holds an equal share)")


def largest_device_count(configs: Sequence[Config], available: int) -> int:
    """The most devices, at most `available`, that every config's shares divide evenly.

    What `train.py --devices all` trains on: e.g. 2 for the default config on a 2-core
    CPU, 1 where num_envs is odd.
    """
    if available < 1:
        raise ValueError(f"available={available} devices: need at least 1")
    return next(count for count in range(available, 0, -1)
                if all(value % count == 0 for config in configs
                       for value in _device_shares(config).values()))


def learning_budget_problems(config: Config) -> list[str]:
    """Why a valid config is unlikely to learn (empty if nothing is wrong), each with its fix."""
    if config.train.replay_ratio == 0 or config.on_policy:
        return []
    problems = []
    if config.num_updates < MIN_UPDATES:
        problems.append(
            f"the run does only {config.num_updates} gradient updates (fewer than "
            f"{MIN_UPDATES}); raise train.replay_ratio={config.train.replay_ratio} or "
            f"train.total_env_steps={config.train.total_env_steps}, or lower "
            f"replay.batch_size={config.replay.batch_size}")
    asked, runs = config.train.replay_ratio, config.effective_replay_ratio
    if abs(runs - asked) > REPLAY_RATIO_TOLERANCE * asked:
        problems.append(
            f"train.replay_ratio={asked} runs as {runs:.3g}: an iteration collects "
            f"{config.transitions_per_iteration} agent steps and updates use batches of "
            f"{config.replay.batch_size}; choose replay.batch_size or train.num_envs so that "
            f"replay_ratio * agent steps per iteration / batch_size is near a whole number "
            f"or its inverse")
    decay = config.agent.policy_average
    if decay > 0 and 1 / (1 - decay) > MAX_AVERAGE_SPAN * config.num_updates:
        problems.append(
            f"agent.policy_average={decay} averages the actor over about {1 / (1 - decay):.0f} "
            f"updates, more than {MAX_AVERAGE_SPAN:.0%} of the run's {config.num_updates}, "
            f"so the evaluated policy still holds much of the early training; lower it to at "
            f"most {1 - 1 / (MAX_AVERAGE_SPAN * max(config.num_updates, 1)):.4f}")
    return problems


def _with_scenario_size(env: EnvConfig, raw: Any) -> EnvConfig:
    """`env` with its scenario's swarm size; ConfigError for an unknown scenario or an
    `env.num_uavs` that contradicts it."""
    if not env.scenario:
        return env
    try:
        scenario = get_scenario(env.scenario)
    except ValueError as error:
        raise ConfigError(f"env.scenario: {error}") from None
    given = raw.get("num_uavs") if isinstance(raw, Mapping) else None
    if given is not None and given != scenario.num_uavs:
        raise ConfigError(f"env.num_uavs={short_repr(given)} contradicts "
                          f"env.scenario={scenario.name!r} ({scenario.num_uavs} UAVs): "
                          f"drop env.num_uavs or set it to {scenario.num_uavs}")
    return dataclasses.replace(env, num_uavs=scenario.num_uavs)


def config_from_dict(raw: Any) -> Config:
    """A validated `Config` from a nested mapping (the YAML document)."""
    if raw is None:
        raw = {}
    if not isinstance(raw, Mapping):
        raise ConfigError(f"a config must be a mapping of sections {list(SECTIONS)}, "
                          f"got {short_repr(raw)}")
    unknown = _unknown_names(raw, list(SECTIONS))
    if unknown:
        raise ConfigError(f"unknown section(s) {short_repr(unknown, 200)}; known sections: "
                          f"{list(SECTIONS)}")
    sections = {name: _build_section(name, cls, raw.get(name)) for name, cls in SECTIONS.items()}
    sections["env"] = _with_scenario_size(sections["env"], raw.get("env"))
    config = _check_consistency(Config(**sections))
    for problem in learning_budget_problems(config):
        warnings.warn(problem, LearningBudgetWarning, stacklevel=2)
    return config


def _plain(value: Any) -> Any:
    """`value` with its mappings as dicts and its tuples as lists, all the way down."""
    if isinstance(value, Mapping):
        return {key: _plain(item) for key, item in value.items()}
    if isinstance(value, (tuple, list)):
        return [_plain(item) for item in value]
    return value


def config_to_dict(config: Config) -> dict[str, Any]:
    """Plain nested dict (lists, not tuples) that `config_from_dict` reads back."""
    out = {}
    for name in SECTIONS:
        section = {}
        for field in dataclasses.fields(getattr(config, name)):
            value = getattr(getattr(config, name), field.name)
            section[field.name] = _plain(value)
        out[name] = section
    return out


def computation_dict(config: Config | Mapping[str, Any]) -> dict[str, Any]:
    """`config_to_dict(config)` (or such a dict) without the `STORAGE_FIELDS`, nor the
    `LATER_FIELDS` at their defaults: what must be equal for two runs to compute the
    same thing."""
    raw = config_to_dict(config) if isinstance(config, Config) else config
    out = {name: dict(section) if isinstance(section, Mapping) else section
           for name, section in raw.items()}
    for field in STORAGE_FIELDS:
        section, key = field.split(".")
        if isinstance(out.get(section), dict):
            out[section].pop(key, None)
    for field, default in LATER_FIELDS.items():
        section, key = field.split(".")
        if isinstance(out.get(section), dict) and out[section].get(key, default) == default:
            out[section].pop(key, None)
    return out


def config_differences(saved: dict, expected: dict) -> list[str]:
    """``section.key: a (saved) vs b (given)`` for each key two config dicts disagree on."""
    keys = []
    for section in sorted(set(saved) | set(expected)):
        a, b = saved.get(section, {}), expected.get(section, {})
        if not isinstance(a, dict) or not isinstance(b, dict):
            keys.append(section)
            continue
        keys += [f"{section}.{k}: {a.get(k)!r} (saved) vs {b.get(k)!r} (given)"
                 for k in sorted(set(a) | set(b)) if a.get(k) != b.get(k)]
    return keys


class _TooLarge(Exception):
    """A YAML document nests deeper than `MAX_TREE_DEPTH` or holds more than
    `MAX_TREE_VALUES` nodes (raised while it is read, so reading stops there)."""


class _BoundedLoader(yaml.SafeLoader):
    """PyYAML's safe loader, which stops reading a document at its `MAX_TREE_VALUES`-th
    node or `MAX_TREE_DEPTH` levels deep. The pure-Python reader takes some 100 us a node
    (a minute for a 1 MB list, 0.8 s for 5000 values), time quadratic in the depth (4 s
    for 1000 nested lists), and its recursive composer ends deep documents in a
    RecursionError."""

    depth = 0
    nodes = 0

    def _too_large(self, what: str) -> _TooLarge:
        return _TooLarge(f"{what} (reading stopped at line {self.get_mark().line + 1})")

    def fetch_flow_collection_start(self, token_class: Any) -> None:
        """Stops scanning at a `[` or `{` `MAX_TREE_DEPTH` levels deep: the scanner
        looks ahead to the end of every open flow collection (a key may follow it)."""
        if self.flow_level >= MAX_TREE_DEPTH:
            raise self._too_large(f"nests values more than {MAX_TREE_DEPTH} levels deep")
        super().fetch_flow_collection_start(token_class)

    def compose_node(self, parent: Any, index: Any) -> Any:
        self.depth += 1
        self.nodes += 1
        try:
            if self.depth > MAX_TREE_DEPTH:
                raise self._too_large(f"nests values more than {MAX_TREE_DEPTH} levels deep")
            if self.nodes > MAX_TREE_VALUES:
                raise self._too_large(f"holds more than {MAX_TREE_VALUES} values")
            return super().compose_node(parent, index)
        finally:
            self.depth -= 1


def parse_yaml(text: str) -> Any:
    """`yaml.safe_load(text)`, refused when it cannot be a config's value or is too large.

    Raises:
        ValueError: a reason that follows the name of what was parsed (``is not valid
            YAML: …``, ``holds a value that PyYAML cannot convert (…)``, ``holds more than
            5000 values …``), whatever PyYAML raised (its ValueError for an integer of
            more than 4300 digits, or a date such as 2001-13-01).
    """
    try:
        tree = yaml.load(text, Loader=_BoundedLoader)  # noqa: S506 (a SafeLoader)
    except _TooLarge as error:
        raise ValueError(str(error)) from None
    except yaml.YAMLError as error:
        raise ValueError(f"is not valid YAML: {error}") from None
    except ValueError as error:
        raise ValueError(f"holds a value that PyYAML cannot convert ({error})") from None
    problem = tree_problem(tree, MAX_TREE_VALUES, MAX_TREE_DEPTH)
    if problem:
        raise ValueError(problem)
    return tree


def read_yaml(path: str | Path, what: str = "config",
              error: type[ConfigError] = ConfigError) -> Any:
    """The YAML tree of the file `path` (at most `MAX_FILE_BYTES`, then `parse_yaml`).

    Raises:
        `error`: the file is missing, unreadable, too large, not UTF-8 text, not YAML or
            too large a tree; the message names it as `what` (``config``, ``sweep``...).
    """
    name = f"{what} {str(path)!r}"
    try:
        with open(path, "rb") as handle:
            data = handle.read(MAX_FILE_BYTES + 1)
    except OSError as problem:
        raise error(f"cannot read {name}: {problem.strerror}") from None
    if len(data) > MAX_FILE_BYTES:
        raise error(f"{name} is larger than {MAX_FILE_BYTES} bytes; a {what} file is a few kB")
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as problem:
        raise error(f"{name} is not UTF-8 text ({problem.reason} at byte "
                    f"{problem.start})") from None
    try:
        return parse_yaml(text)
    except ValueError as problem:
        raise error(f"{name} {problem}") from None


def apply_overrides(raw: Mapping[str, Any], overrides: Sequence[str]) -> dict[str, Any]:
    """`raw` with ``section.key=value`` overrides applied (value parsed as YAML)."""
    result = {name: dict(section) if isinstance(section, Mapping) else section
              for name, section in raw.items()}
    for item in overrides:
        shown = short_repr(item, 120)
        path, sep, text = item.partition("=")
        parts = path.strip().split(".")
        if not sep or len(parts) < 2 or not all(parts):
            raise ConfigError(f"override {shown} is invalid: expected section.key=value "
                              f"(e.g. agent.gamma=0.95)")
        if parts[0] not in SECTIONS:
            raise ConfigError(f"override {shown}: unknown section {short_repr(parts[0])}; "
                              f"known sections: {list(SECTIONS)}")
        try:
            value = parse_yaml(text)
        except ValueError as error:
            raise ConfigError(f"override {shown}: the value {error}") from None
        node = result.setdefault(parts[0], {})
        if node is None:
            node = result[parts[0]] = {}
        if not isinstance(node, dict):
            raise ConfigError(f"override {shown}: section {parts[0]!r} is "
                              f"{short_repr(node)}, not a mapping")
        for part in parts[1:-1]:
            child = node.get(part)
            node[part] = dict(child) if isinstance(child, Mapping) else {}
            node = node[part]
        node[parts[-1]] = value
    return result


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> Config:
    """Read a YAML config, apply ``section.key=value`` overrides, validate.

    Raises:
        ConfigError: missing, unreadable or oversized file (`read_yaml`), bad YAML,
            unknown key, bad value.
    """
    raw = read_yaml(path)
    if raw is not None and not isinstance(raw, Mapping):
        raise ConfigError(f"config {str(path)!r} must be a mapping of sections {list(SECTIONS)}")
    return config_from_dict(apply_overrides(raw or {}, overrides))


def save_config(config: Config, path: str | Path) -> None:
    """Write the resolved config as YAML (readable by `load_config`), atomically: a
    process killed while writing leaves the old file or none, never half a file, and
    the file is fsynced (`uavdef_jax.files.write_text_atomically`)."""
    write_text_atomically(path, yaml.safe_dump(config_to_dict(config), sort_keys=False))
