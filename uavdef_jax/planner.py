"""A PRIVILEGED model-predictive planner: an estimate of each scenario's ceiling.

The planner reads the TRUE env state (positions, the enemy's guidance law) and plans
with the env's own step, so it is never a learner's input or teacher: its success
rate estimates what the task allows (a lower bound of the ceiling), nothing more.

Every `replan_every` cycles it runs the cross-entropy method (CEM) over action
sequences of the whole swarm. A candidate is a sequence of per-UAV offsets
(`horizon / block_cycles` blocks, each held `block_cycles` cycles) added to the
actions of the privileged intercept heuristic (`privileged_intercept`: the intercept
baseline's logic on the true state) in closed loop; after the horizon the heuristic
flies alone until the episode ends. Given the actions, an episode is deterministic:
detection noise changes only observations, which the privileged policy never reads,
and a kill draw only ends the episode. So one simulated rollout per candidate gives
its exact success probability, `1 - prod(1 - p_shot)` over the shots fired before the
episode ends (`num_futures=0`, the default), with no sampling noise; `num_futures > 0`
instead scores it on that many sampled futures of kill draws, common to all
candidates (the planner's own keys, never the episode's). The UAVs do not interact,
so each UAV's part of the plan is chosen by its own kill chance (`decide`). The planner
acts on the best plan found and keeps it, shifted, as the next warm start.
docs/planner.md has the knobs, the compute per decision and the measured curve.
"""

from __future__ import annotations

import dataclasses
import math
import time
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uavdef_jax.baselines import OwnView, intercept_actions
from uavdef_jax.env.combat import kill_probability
from uavdef_jax.env.draws import StepDraws, sample_step_draws
from uavdef_jax.env.dynamics import enemy_velocity
from uavdef_jax.env.environment import UAVDefenseEnv
from uavdef_jax.env.geometry import norm
from uavdef_jax.env.params import EnvParams
from uavdef_jax.env.state import EnvState
from uavdef_jax.evaluation.rollouts import (
    EpisodeOutcomes,
    as_outcomes,
    play_first_episodes_with_carry,
)
from uavdef_jax.evaluation.stats import summarize_outcomes

PLANNER = "planner"  # its name among the policies of the commands
PRIVILEGED = True  # the planner reads the true state: label every result with it
# Weight of the tie-breaker, per field unit of a UAV's closest approach to the enemy: it
# orders parts of (nearly) equal kill chance, as when no candidate gets a shot, pulling
# the search towards the enemy, and is too small to outweigh a real kill chance (a shot
# adds >= 0.01 to -log P(miss) except at the very edge of the kill model).
TIE_BREAK = 1e-4


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Knobs of the planner (hashable: a static jit argument). Times in env cycles.

    num_samples: candidate plans per CEM iteration, >= 2 (two of them are the warm
        starts: the current mean and the heuristic alone).
    num_iterations: CEM iterations per decision (refits of the mean and std to the elites).
    num_elites: candidates the refit uses, 1..num_samples.
    horizon: cycles a plan covers (the heuristic alone flies after it); a multiple of
        block_cycles. 80 cycles cover nearly every episode of the default field.
    block_cycles: cycles each block of offsets is held.
    replan_every: cycles between two decisions; a multiple of block_cycles, <= horizon.
    num_futures: 0 scores a plan by its exact success probability; > 0 by the mean
        success over that many sampled futures of kill draws (common to all candidates).
    per_uav: choose each UAV's part of the plan by its own kill chance (`decide`); False
        ranks whole plans by the swarm's success.
    init_std: the std of the offsets at each decision, as a fraction of the action bounds.
    max_offset: offsets are clipped to +-this fraction of the bounds (2 lets an offset
        reverse any action of the heuristic; the sum is clipped to the bounds).
    """

    num_samples: int = 64
    num_iterations: int = 3
    num_elites: int = 8
    horizon: int = 80
    block_cycles: int = 10
    replan_every: int = 10
    num_futures: int = 0
    per_uav: bool = True
    init_std: float = 1.0
    max_offset: float = 2.0

    def __post_init__(self) -> None:
        for name, low in (("num_samples", 2), ("num_iterations", 1), ("num_elites", 1),
                          ("horizon", 1), ("block_cycles", 1), ("replan_every", 1),
                          ("num_futures", 0)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < low:
                raise ValueError(f"PlannerConfig.{name}={value!r} must be an integer >= {low}")
        if not isinstance(self.per_uav, bool):
            raise ValueError(f"PlannerConfig.per_uav={self.per_uav!r} must be a bool")
        for name in ("init_std", "max_offset"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not (
                    math.isfinite(value) and value > 0):
                raise ValueError(f"PlannerConfig.{name}={value!r} must be a finite number > 0")
        if self.num_elites > self.num_samples:
            raise ValueError(f"PlannerConfig.num_elites={self.num_elites} must be <= "
                             f"num_samples={self.num_samples}")
        if self.horizon % self.block_cycles:
            raise ValueError(f"PlannerConfig.horizon={self.horizon} must be a multiple of "
                             f"block_cycles={self.block_cycles}")
        if self.replan_every % self.block_cycles or self.replan_every > self.horizon:
            raise ValueError(f"PlannerConfig.replan_every={self.replan_every} must be a "
                             f"multiple of block_cycles={self.block_cycles} and <= "
                             f"horizon={self.horizon}")

    @property
    def num_blocks(self) -> int:
        """Blocks of offsets in a plan."""
        return self.horizon // self.block_cycles

    def candidates_per_decision(self) -> int:
        """Candidate rollouts simulated per decision (each to the end of its episode)."""
        return self.num_samples * self.num_iterations


DEFAULT_CONFIG = PlannerConfig()


class PlannerStats(NamedTuple):
    """Compute of a `run_planner` call (the episodes' decisions only)."""

    decisions: int  # decisions taken in episodes still running, over all episodes
    env_steps: int  # env steps simulated by those decisions (every candidate's rollout)
    seconds: float  # wall time of the episodes, compile excluded
    compile_seconds: float

    def as_dict(self) -> dict:
        """JSON-ready, with the per-decision figures."""
        return {**self._asdict(),
                "env_steps_per_decision": self.env_steps / max(self.decisions, 1),
                "seconds_per_decision": self.seconds / max(self.decisions, 1)}


def privileged_view(state: EnvState, params: EnvParams) -> OwnView:
    """What every UAV would see with perfect sensing: the true enemy position and the
    velocity its true guidance law gives it (PRIVILEGED: never an observation)."""
    shape = (params.num_uavs, 2)
    enemy_vel = enemy_velocity(state.enemy_pos, state.target_pos, state.guidance, params)
    return OwnView(target=jnp.broadcast_to(state.target_pos, shape), pos=state.uav_pos,
                   vel=state.uav_vel, enemy=jnp.broadcast_to(state.enemy_pos, shape),
                   enemy_vel=jnp.broadcast_to(enemy_vel, shape))


def privileged_intercept(state: EnvState, params: EnvParams) -> jax.Array:
    """The intercept heuristic on the true state (PRIVILEGED): action [N, 2], units/s^2."""
    return intercept_actions(privileged_view(state, params), params)


def action_bounds(params: EnvParams) -> jax.Array:
    """(a_par, a_perp) bounds [2], units/s^2."""
    return jnp.stack([params.accel_tangential_max, params.accel_normal_max])


def planned_action(state: EnvState, offset: jax.Array, params: EnvParams) -> jax.Array:
    """The privileged heuristic's action plus `offset` [N, 2], clipped to the bounds."""
    bound = action_bounds(params)
    return jnp.clip(privileged_intercept(state, params) + offset, -bound, bound)


def _no_kill_draws(params: EnvParams) -> StepDraws:
    """Draws under which no shot kills (kill_u = 1) and detections are exact: the
    rollout then flies to the episode's end and the kill chances are summed up."""
    shapes = jax.eval_shape(sample_step_draws, jax.random.key(0), params)
    zeros = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    return zeros._replace(kill_u=jnp.ones_like(zeros.kill_u))


class UavScores(NamedTuple):
    """What one rollout says about each UAV's part (N = num_uavs, F = num_futures)."""

    log_miss: jax.Array  # [N] log P(none of the UAV's shots kills)
    hits: jax.Array  # [N, F] bool, one of its shots kills in each sampled future
    closest: jax.Array  # [N] its closest approach to the enemy
    crashed: jax.Array  # [N] bool, it left the field


class _Rollout(NamedTuple):
    state: EnvState
    cycle: jax.Array  # [] int32, cycles simulated
    done: jax.Array  # [] bool
    scores: UavScores


def plan_value(state: EnvState, done: jax.Array, plan: jax.Array, future_key: jax.Array,
               params: EnvParams, config: PlannerConfig) -> tuple[UavScores, jax.Array]:
    """Each UAV's part in one plan's outcome from one (true) state, and the env steps
    it took to know it.

    Rolls `UAVDefenseEnv.step_without_reset` from `state` with `planned_action` (the
    plan's offsets [num_blocks, N, 2] for `horizon` cycles, then none) and no kill until
    the episode ends (impact, crash or timeout), summing up every shot's kill chance;
    the sampled futures draw their kills from `future_key` (the same for every plan).
    An episode already `done` takes 0 steps.
    """
    env = UAVDefenseEnv()
    draws = _no_kill_draws(params)

    def running(r: _Rollout) -> jax.Array:
        return ~r.done

    def step(r: _Rollout) -> _Rollout:
        block = jnp.minimum(r.cycle // config.block_cycles, config.num_blocks - 1)
        offset = jnp.where(r.cycle < config.horizon, plan[block], 0.0)
        _, state, _, terminated, truncated, info = env.step_without_reset(
            r.state, planned_action(r.state, offset, params), draws, params)
        distance = norm(state.enemy_pos - state.uav_pos)  # [N], the distances shots use
        shot = jnp.where(info["fired"], kill_probability(distance, params), 0.0)
        kill_u = jax.random.uniform(jax.random.fold_in(future_key, r.cycle),
                                    (params.num_uavs, config.num_futures))
        old = r.scores
        scores = UavScores(old.log_miss + jnp.log1p(-shot), old.hits | (kill_u < shot[:, None]),
                           jnp.minimum(old.closest, distance), old.crashed | info["crashed"])
        return _Rollout(state, r.cycle + 1, terminated | truncated, scores)

    n = params.num_uavs
    start = UavScores(jnp.zeros(n), jnp.zeros((n, config.num_futures), bool),
                      norm(state.enemy_pos - state.uav_pos), jnp.zeros(n, bool))
    end = jax.lax.while_loop(running, step, _Rollout(state, jnp.int32(0), done, start))
    return end.scores, end.cycle


def part_quality(scores: UavScores, config: PlannerConfig) -> jax.Array:
    """How good each UAV's part of each plan is, [..., N], higher is better.

    With `per_uav`: minus the UAV's log miss probability (exact) or its hit rate over
    the sampled futures, minus `TIE_BREAK` times its closest approach to the enemy,
    -inf if it crashed. Without: the swarm's success minus `TIE_BREAK` times its
    closest approach, -inf if a UAV crashed, the same for every UAV of the plan.
    """
    if not config.per_uav:
        swarm = swarm_success(scores, config) - TIE_BREAK * jnp.min(scores.closest, axis=-1)
        swarm = jnp.where(jnp.any(scores.crashed, axis=-1), -jnp.inf, swarm)
        return jnp.broadcast_to(swarm[..., None], scores.closest.shape)
    kill = jnp.mean(scores.hits, axis=-1) if config.num_futures else -scores.log_miss
    return jnp.where(scores.crashed, -jnp.inf, kill - TIE_BREAK * scores.closest)


def swarm_success(scores: UavScores, config: PlannerConfig) -> jax.Array:
    """The swarm's success probability [...] from its UAVs' parts [..., N]: exact, or
    the share of sampled futures in which some UAV kills."""
    if config.num_futures:
        return jnp.mean(jnp.any(scores.hits, axis=-2), axis=-1)
    return 1.0 - jnp.exp(jnp.sum(scores.log_miss, axis=-1))


def decide(key: jax.Array, state: EnvState, done: jax.Array, warm: jax.Array,
           params: EnvParams, config: PlannerConfig) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One decision of the planner for ONE episode: CEM over the swarm's offsets.

    The UAVs do not interact in the model (their motion is their own, the enemy's path
    ignores them) and a rollout without kills ends when the enemy reaches the target,
    whoever flies where, unless a UAV crashes. So the swarm's miss probability is the
    product of its UAVs' and each UAV's part can be chosen alone. With `per_uav` the
    elites, the refit and the best plan are per UAV, from the same joint rollouts, and
    the plan returned joins each UAV's best part (its joint score is exact for a
    crash-free plan): S candidates then search as S^N joint ones would. Without, whole
    plans are ranked by the swarm's success. Either way the best plan is at least as
    good as the warm starts (the previous plan shifted, and the heuristic alone).

    Args:
        key: the planner's own key for this decision (candidates, sampled futures).
        state: the episode's TRUE state (PRIVILEGED).
        done: [] bool, the episode has already ended (nothing is simulated).
        warm: [num_blocks, N, 2] the warm start (the previous plan, shifted).

    Returns:
        the best plan found [num_blocks, N, 2] (offsets in units/s^2), its success
        probability (`swarm_success`), and the env steps simulated ([] int32).
    """
    bound = action_bounds(params)
    limit = config.max_offset * bound
    shape = (config.num_samples, config.num_blocks, params.num_uavs, 2)
    sample_key, future_key = jax.random.split(key)
    score_all = jax.vmap(plan_value, (None, None, 0, None, None, None))
    per_uav = jax.vmap(lambda plans, rows: plans[rows], (2, 1), 2)  # rows [K, N] of [S, B, N, 2]

    def iteration(carry, iteration_key):
        mean, std, best, steps = carry
        noise = jax.random.normal(iteration_key, shape)
        candidates = jnp.clip(mean + std * noise, -limit, limit)
        candidates = candidates.at[0].set(mean).at[1].set(0.0)  # warm starts
        scores, lengths = score_all(state, done, candidates, future_key, params, config)
        quality = part_quality(scores, config)  # [S, N]
        elites = per_uav(candidates, jax.lax.top_k(quality.T, config.num_elites)[1].T)
        top = jnp.argmax(quality, axis=0)  # [N], each UAV's best candidate
        best_plan, best_scores, best_quality = best
        better = quality[top, uavs] > best_quality  # [N]
        best = (jnp.where(better[:, None], per_uav(candidates, top[None])[0], best_plan),
                jax.tree.map(lambda new, old: jnp.where(
                    better.reshape((n,) + (1,) * (old.ndim - 1)), new[top, uavs], old),
                    scores, best_scores),
                jnp.maximum(quality[top, uavs], best_quality))
        return (jnp.mean(elites, axis=0), jnp.std(elites, axis=0), best,
                steps + jnp.sum(lengths)), None

    n = params.num_uavs
    uavs = jnp.arange(n)
    worst = UavScores(jnp.zeros(n), jnp.zeros((n, config.num_futures), bool),
                      jnp.full(n, jnp.inf), jnp.ones(n, bool))
    std = jnp.broadcast_to(config.init_std * bound, shape[1:])
    init = (warm, std, (warm, worst, jnp.full(n, -jnp.inf)), jnp.int32(0))
    _, _, (plan, scores, _), steps = jax.lax.scan(
        iteration, init, jax.random.split(sample_key, config.num_iterations))[0]
    return plan, swarm_success(scores, config), steps


def shift_plan(plan: jax.Array, config: PlannerConfig) -> jax.Array:
    """The plan [..., num_blocks, N, 2] `replan_every` cycles later: its blocks moved
    forward, zeros (the heuristic alone) at the end."""
    blocks = config.replan_every // config.block_cycles
    tail = jnp.zeros_like(plan[..., :blocks, :, :])
    return jnp.concatenate([plan[..., blocks:, :, :], tail], axis=-3)


def planner_actor(params: EnvParams, num_episodes: int, config: PlannerConfig = DEFAULT_CONFIG):
    """The PRIVILEGED planner as an actor of `play_first_episodes_with_carry`: `(act, carry)`.

    `act(key, obs, state, done, carry)` reads the TRUE `state` of the `num_episodes`
    episodes (never `obs`) and, every `replan_every` cycles (all episodes are in step),
    replans each with `decide` from its own split of `key`. Its carry is (plans
    [E, num_blocks, N, 2], the cycle [], decisions [E] and env steps simulated [E] of
    the episodes still running).
    """
    batched_decide = jax.vmap(decide, (0, 0, 0, 0, None, None))

    def act(act_key, obs, state, done, carry):
        del obs
        plan, cycle, decisions, steps = carry

        def replan(plan, decisions, steps):
            new, _, used = batched_decide(jax.random.split(act_key, num_episodes), state, done,
                                          shift_plan(plan, config), params, config)
            return new, decisions + (~done).astype(jnp.int32), steps + used

        plan, decisions, steps = jax.lax.cond(
            cycle % config.replan_every == 0, replan, lambda *c: c, plan, decisions, steps)
        offset = plan[:, (cycle % config.replan_every) // config.block_cycles]
        action = jax.vmap(planned_action, (0, 0, None))(state, offset, params)
        return action, (plan, cycle + 1, decisions, steps)

    zeros = jnp.zeros(num_episodes, jnp.int32)
    plan = jnp.zeros((num_episodes, config.num_blocks, params.num_uavs, 2))
    return act, (plan, jnp.int32(0), zeros, zeros)


@partial(jax.jit, static_argnames=("env", "num_episodes", "config"))
def _planner_episodes(env: UAVDefenseEnv, params: EnvParams, key: jax.Array,
                      num_episodes: int, config: PlannerConfig):
    act, carry = planner_actor(params, num_episodes, config)
    return play_first_episodes_with_carry(env, act, params, key, num_episodes, carry)


def run_planner(env: UAVDefenseEnv, params: EnvParams, key: jax.Array, num_episodes: int,
                config: PlannerConfig = DEFAULT_CONFIG) -> tuple[EpisodeOutcomes, PlannerStats]:
    """Play `num_episodes` episodes with the PRIVILEGED planner, all in one compiled loop.

    The episodes and the env's draws are those that `run_episodes` plays with the same
    `key` (the same reset keys, the same step keys); the planner draws from its own
    stream (the actor's keys of `play_first_episodes_with_carry`) and never sees the
    env's step keys. Returns the outcomes (`summarize_outcomes` reads them) and the
    compute (`PlannerStats`).

    Raises:
        ValueError: `num_episodes` < 1.
    """
    if num_episodes < 1:
        raise ValueError(f"num_episodes={num_episodes} must be >= 1")
    start = time.perf_counter()
    compiled = _planner_episodes.lower(env, params, key, num_episodes, config).compile()
    compiled_at = time.perf_counter()
    raw, (_, _, decisions, steps) = jax.block_until_ready(compiled(params, key))
    seconds = time.perf_counter() - compiled_at
    stats = PlannerStats(decisions=int(np.sum(decisions)),
                         env_steps=int(np.sum(np.asarray(steps, np.int64))),
                         seconds=seconds, compile_seconds=compiled_at - start)
    return as_outcomes(raw, params), stats


@partial(jax.jit, static_argnames=("env", "num_episodes"))
def _heuristic_episodes(env: UAVDefenseEnv, params: EnvParams, key: jax.Array,
                        num_episodes: int):
    def act(act_key, obs, state, done, carry):
        del act_key, obs, done
        return jax.vmap(privileged_intercept, (0, None))(state, params), carry

    return play_first_episodes_with_carry(env, act, params, key, num_episodes, ())[0]


def run_privileged_heuristic(env: UAVDefenseEnv, params: EnvParams, key: jax.Array,
                             num_episodes: int) -> EpisodeOutcomes:
    """The planner's warm start and tail alone, `privileged_intercept` (PRIVILEGED), on
    the episodes `run_planner` and `run_episodes` play with the same `key`."""
    if num_episodes < 1:
        raise ValueError(f"num_episodes={num_episodes} must be >= 1")
    return as_outcomes(_heuristic_episodes(env, params, key, num_episodes), params)


def planner_summary(env: UAVDefenseEnv, params: EnvParams, key: jax.Array, num_episodes: int,
                    config: PlannerConfig = DEFAULT_CONFIG) -> dict:
    """`summarize_outcomes` of `run_planner`, labelled `"privileged": true`, with the
    planner's config and compute (`PlannerStats.as_dict` and the candidates per decision)."""
    outcomes, stats = run_planner(env, params, key, num_episodes, config)
    summary = summarize_outcomes(outcomes)
    summary.update(privileged=PRIVILEGED, planner=dataclasses.asdict(config),
                   compute={**stats.as_dict(),
                            "candidates_per_decision": config.candidates_per_decision()})
    return summary


def format_compute(summary: dict) -> str:
    """One line on a `planner_summary`'s compute per decision."""
    compute = summary["compute"]
    return (f"planner (PRIVILEGED: reads the true state; a ceiling estimate, never a learner's "
            f"input): {compute['decisions']} decisions, {compute['candidates_per_decision']} "
            f"candidate rollouts and {compute['env_steps_per_decision']:.0f} env steps per "
            f"decision, {1e3 * compute['seconds_per_decision']:.2f} ms per decision (batched "
            f"over the episodes), compile {compute['compile_seconds']:.1f} s")
