"""Population-based training's exploit and explore step, on device (Jaderberg et al., 2017).

A population is `num_populations` independent populations of `population_size`
members each, stacked on one member axis (population-major: member m of
population p is index p * population_size + m) and trained in one vmapped
program whose traced hyperparameters (`uavdef_jax.training.traced`) are the
ones PBT moves. Between two chunks, `exploit_and_explore` ranks each
population's members by a score (greedy success on selection episodes), lets
each of its bottom `replaced` members copy the networks and optimiser states
(and, as an option, the replay buffer) of a member drawn uniformly from its top
`replaced`, and perturbs the copied hyperparameters: with probability
`resample_probability` a fresh draw from the field's range, else the parent's
value times one of `perturb_factors`, clipped to the range. Members that are
not replaced keep their state and values exactly. Everything is one jitted
program over device arrays: the train state never leaves the device.

The draws of population p at exploit step `chunk` come from
fold_in(fold_in(key(PBT_STREAM), seed_p), chunk) alone, so a resumed run
repeats them and a population draws the same whatever others train beside it.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uavdef_jax.training.traced import Hyperparameters

PBT_STREAM = 0xB7  # the root of every exploit step's draws
UNIFORM, LOG_UNIFORM, CHOICE = "uniform", "log_uniform", "choice"


@dataclasses.dataclass(frozen=True)
class FieldRange:
    """Where PBT may move one traced field: `kind` uniform or log_uniform over [low,
    high], or choice among `choices` (resampled, never perturbed)."""

    name: str  # dotted config field, one of `TRACEABLE_FIELDS`
    kind: str
    low: float = 0.0
    high: float = 0.0
    choices: tuple[float, ...] = ()
    integer: bool = False  # an int field: its values are int32 (choice only)

    def sample(self, key: jax.Array, shape: tuple[int, ...]) -> jax.Array:
        """Fresh draws of the field [shape], in its range."""
        if self.kind == CHOICE:
            table = jnp.asarray(self.choices, jnp.int32 if self.integer else jnp.float32)
            return table[jax.random.randint(key, shape, 0, len(self.choices))]
        if self.kind == LOG_UNIFORM:
            return jnp.exp(jax.random.uniform(key, shape, jnp.float32, math.log(self.low),
                                              math.log(self.high)))
        return jax.random.uniform(key, shape, jnp.float32, self.low, self.high)

    def clip(self, values: jax.Array) -> jax.Array:
        """`values` clipped to [low, high] (a choice field's values are left as they are)."""
        if self.kind == CHOICE:
            return values
        return jnp.clip(values, np.float32(self.low), np.float32(self.high))


@dataclasses.dataclass(frozen=True)
class ExploitPlan:
    """The static settings of an exploit step (hashable: a jit static argument)."""

    population_size: int
    replaced: int  # members replaced per population, and the top members they copy from
    fields: tuple[FieldRange, ...]
    resample_probability: float
    perturb_factors: tuple[float, ...]
    copy_replay: bool


class ExploitResult(NamedTuple):
    """What one exploit step did, [num_members] each (population-major)."""

    parents: jax.Array  # int32: the member (index within its population) whose state it holds
    replaced: jax.Array  # bool: whether it copied a parent (else it is its own parent)


def select_parents(key: jax.Array, scores: jax.Array, replaced: int) -> jax.Array:
    """The parent of every member of one population [population_size] (int32).

    Members are ranked by `scores` [population_size], best first, ties broken by the
    lower index; each of the `replaced` lowest-ranked members gets a parent drawn
    uniformly from the `replaced` highest-ranked; every other member is its own parent.
    """
    size = scores.shape[0]
    own = jnp.arange(size, dtype=jnp.int32)
    if replaced == 0:
        return own
    order = jnp.argsort(-scores, stable=True).astype(jnp.int32)
    picks = jax.random.randint(key, (replaced,), 0, replaced)
    return own.at[order[size - replaced:]].set(order[picks])


def explore(key: jax.Array, values: Hyperparameters, parents: jax.Array,
            plan: ExploitPlan) -> Hyperparameters:
    """One population's values [population_size] after members took their `parents`'.

    A member that is its own parent keeps its values exactly; a replaced member
    starts from its parent's and moves each field of `plan.fields`: resampled from
    the field's range with probability `resample_probability`, else multiplied by
    one of `perturb_factors` (uniformly) and clipped to the range (a choice field
    keeps the parent's value when it is not resampled).
    """
    size = parents.shape[0]
    moved = parents != jnp.arange(size, dtype=parents.dtype)
    new = dict(values.values)
    for field, field_key in zip(plan.fields, jax.random.split(key, len(plan.fields)),
                                strict=True):
        resample_key, coin_key, factor_key = jax.random.split(field_key, 3)
        current = jnp.asarray(values.values[field.name])
        inherited = current[parents]
        fresh = field.sample(resample_key, (size,)).astype(current.dtype)
        if field.kind == CHOICE:
            perturbed = inherited
        else:
            factors = jnp.asarray(plan.perturb_factors, jnp.float32)
            factor = factors[jax.random.randint(factor_key, (size,), 0, len(factors))]
            perturbed = field.clip(inherited * factor).astype(current.dtype)
        resampled = jax.random.uniform(coin_key, (size,)) < plan.resample_probability
        new[field.name] = jnp.where(moved, jnp.where(resampled, fresh, perturbed), current)
    return Hyperparameters(new)


def copy_members(state: Any, sources: jax.Array, copy_replay: bool) -> Any:
    """`state` (leaves [num_members, ...]) in which member i holds member `sources[i]`'s
    learner (`state.agent`: networks, optimiser states, update count) and, with
    `copy_replay`, its replay buffer (`state.replay`, when the learner has one);
    everything else (env slots, noise, keys) stays each member's own."""
    take = functools.partial(jax.tree.map, lambda leaf: leaf[sources])
    changes = {"agent": take(state.agent)}
    if copy_replay and getattr(state, "replay", None) is not None:
        changes["replay"] = take(state.replay)
    return state.replace(**changes)


def exploit_keys(seeds: np.ndarray, chunk: int) -> jax.Array:
    """The key of every population's exploit step after `chunk` [num_populations]."""
    root = jax.random.key(PBT_STREAM)
    return jax.vmap(lambda seed: jax.random.fold_in(jax.random.fold_in(root, seed), chunk))(
        jnp.asarray(seeds, jnp.uint32))


def _exploit_and_explore(state: Any, values: Hyperparameters, scores: jax.Array,
                         keys: jax.Array, plan: ExploitPlan):
    size = plan.population_size
    populations = scores.shape[0] // size

    def one_population(key, population_scores, population_values):
        parent_key, explore_key = jax.random.split(key)
        parents = select_parents(parent_key, population_scores, plan.replaced)
        return parents, explore(explore_key, population_values, parents, plan)

    grouped = jax.tree.map(lambda v: jnp.reshape(v, (populations, size)), values)
    parents, new_values = jax.vmap(one_population)(
        keys, jnp.reshape(scores, (populations, size)), grouped)
    sources = (parents + size * jnp.arange(populations, dtype=jnp.int32)[:, None]).reshape(-1)
    state = copy_members(state, sources, plan.copy_replay)
    new_values = jax.tree.map(lambda v: jnp.reshape(v, (-1,)), new_values)
    own = jnp.tile(jnp.arange(size, dtype=jnp.int32), populations)
    flat_parents = parents.reshape(-1)
    return state, new_values, ExploitResult(parents=flat_parents, replaced=flat_parents != own)


def exploit_and_explore(state: Any, values: Hyperparameters, scores: np.ndarray,
                        seeds: np.ndarray, chunk: int, plan: ExploitPlan):
    """One exploit step of every population: (state, values, `ExploitResult`).

    `state` and `values` carry the member axis [num_populations * population_size];
    `scores` [num_members] rank the members (higher is better); `seeds`
    [num_populations] and `chunk` give the draws. The state is donated and each
    leaf keeps its sharding; compiled once per `plan` and shapes.
    """
    shardings = jax.tree.map(lambda leaf: getattr(leaf, "sharding", None), state)
    run = _compiled_exploit(plan, _sharding_key(shardings))
    return run(state, values, jnp.asarray(scores, jnp.float32), exploit_keys(seeds, chunk))


def _sharding_key(shardings: Any) -> Any:
    """`shardings` as a hashable cache key (None where a leaf is not a jax.Array)."""
    leaves, treedef = jax.tree.flatten(shardings, is_leaf=lambda x: x is None)
    return treedef, tuple(leaves)


@functools.lru_cache(maxsize=8)
def _compiled_exploit(plan: ExploitPlan, sharding_key: Any):
    treedef, leaves = sharding_key
    if any(leaf is None for leaf in leaves):
        return jax.jit(functools.partial(_exploit_and_explore, plan=plan), donate_argnums=0)
    shardings = jax.tree.unflatten(treedef, leaves)
    return jax.jit(functools.partial(_exploit_and_explore, plan=plan), donate_argnums=0,
                   out_shardings=(shardings, None, None))
