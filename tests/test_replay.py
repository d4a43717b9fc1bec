"""Replay buffers: against a one-at-a-time NumPy reference, sampling statistics, robustness."""

from __future__ import annotations

import math

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.replay import (
    ReplaySample,
    ReplayState,
    make_prioritised_replay,
    make_uniform_replay,
    select_by_priority,
    sum_tree,
)

ITEM = {"obs": jnp.zeros(3), "action": jnp.zeros(2), "terminated": jnp.zeros((), bool)}


def make_batch(rng: np.random.Generator, size: int) -> dict[str, np.ndarray]:
    return {"obs": rng.normal(size=(size, 3)).astype(np.float32),
            "action": rng.normal(size=(size, 2)).astype(np.float32),
            "terminated": rng.random(size) < 0.5}


def chi2_critical(df: int, z: float = 4.5) -> float:
    """Wilson-Hilferty approximation of the chi-square quantile at normal quantile z."""
    return df * (1 - 2 / (9 * df) + z * math.sqrt(2 / (9 * df))) ** 3


def chi2_statistic(counts: np.ndarray, probabilities: np.ndarray) -> tuple[float, int]:
    expected = counts.sum() * probabilities
    support = expected > 0
    assert np.all(counts[~support] == 0)
    assert np.all(expected[support] >= 5)
    stat = float(np.sum((counts[support] - expected[support]) ** 2 / expected[support]))
    return stat, int(support.sum()) - 1


def tree_leaves(state: ReplayState, capacity: int) -> np.ndarray:
    return np.asarray(sum_tree.leaves(state.sum_tree, capacity))


def assert_tree_consistent(tree, capacity: int) -> None:
    tree = np.asarray(tree)
    size = tree.shape[0] // 2
    assert tree[0] == 0
    np.testing.assert_array_equal(tree[1:size], tree[2:2 * size:2] + tree[3:2 * size:2])
    assert np.all(tree[size + capacity:] == 0)


class ReferenceReplay:
    """The prioritised buffer in plain NumPy, one transition and one update at a time."""

    def __init__(self, capacity: int, alpha: float, mu: float, b: float):
        self.capacity, self.alpha, self.mu, self.b = capacity, alpha, mu, b
        self.experience = {name: np.zeros((capacity, *leaf.shape), leaf.dtype)
                           for name, leaf in ITEM.items()}
        self.priorities = np.zeros(capacity, np.float32)
        self.leaves = np.zeros(capacity, np.float32)
        self.max_priority = np.float32(1)
        self.insert_position = self.size = 0

    def _set(self, slot: int, priority) -> None:
        priority = np.float32(priority)
        self.priorities[slot] = priority
        self.leaves[slot] = (np.float32(self.mu) * np.power(priority, np.float32(self.alpha))
                             + np.float32(self.b))

    def add(self, batch, priorities=None) -> None:
        for row in range(len(batch["obs"])):
            slot = self.insert_position
            for name, values in batch.items():
                self.experience[name][slot] = values[row]
            if priorities is None:
                self._set(slot, self.max_priority)
            else:
                self._set(slot, priorities[row])
                self.max_priority = max(self.max_priority, np.float32(priorities[row]))
            self.insert_position = (slot + 1) % self.capacity
            self.size = min(self.size + 1, self.capacity)

    def update(self, indices, priorities) -> None:
        for index, priority in zip(indices, priorities, strict=True):
            if 0 <= index < self.size:
                self._set(index, priority)
                self.max_priority = max(self.max_priority, np.float32(priority))

    def assert_matches(self, state: ReplayState, exact_leaves: bool) -> None:
        for name, stored in self.experience.items():
            np.testing.assert_array_equal(np.asarray(state.experience[name]), stored)
        np.testing.assert_array_equal(np.asarray(state.priorities), self.priorities)
        assert state.max_priority == self.max_priority
        assert (int(state.insert_position), int(state.size)) == (self.insert_position, self.size)
        leaves = tree_leaves(state, self.capacity)
        if exact_leaves:
            np.testing.assert_array_equal(leaves, self.leaves)
        else:
            np.testing.assert_allclose(leaves, self.leaves, rtol=1e-6)
        assert np.all(leaves[self.size:] == 0)
        assert_tree_consistent(state.sum_tree, self.capacity)
        np.testing.assert_allclose(float(state.sum_tree[1]), self.leaves.astype(np.float64).sum(),
                                   rtol=1e-5)


DEFAULT_TOP = sum_tree.TOP_LOG2  # these small trees are rebuilt whole; 4 keeps low heights
SCENARIOS = {  # capacity, add_batch_size, update size, alpha, mu, b, sum_tree.TOP_LOG2
    "37-wrap": (37, 5, 16, 0.6, 1.0, 0.0, DEFAULT_TOP),
    "1000-exact": (1000, 300, 64, 1.0, 1.0, 0.0, DEFAULT_TOP),
    "1000-low-heights": (1000, 300, 64, 1.0, 1.0, 0.0, 4),
    "8-full-batch": (8, 8, 8, 0.6, 2.0, 0.5, DEFAULT_TOP),
}


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_prioritised_matches_one_at_a_time_reference(scenario, monkeypatch):
    capacity, add_size, update_size, alpha, mu, b, top_log2 = SCENARIOS[scenario]
    monkeypatch.setattr(sum_tree, "TOP_LOG2", top_log2)
    replay = make_prioritised_replay(capacity, add_size, 4, alpha=alpha, mu=mu, b=b)
    add = jax.jit(replay.add)
    add_default = jax.jit(lambda state, batch: replay.add(state, batch))
    update = jax.jit(replay.update_priorities)
    reference = ReferenceReplay(capacity, alpha, mu, b)
    rng = np.random.default_rng(capacity)
    state = replay.init(ITEM)
    exact = alpha == 1.0 and mu == 1.0 and b == 0.0
    reference.assert_matches(state, exact)
    for step in range(3 * capacity // add_size + 3):  # wraps around at least twice
        batch = make_batch(rng, add_size)
        if step % 3 == 1:
            state = add_default(state, batch)
            reference.add(batch)
        else:
            priorities = (10.0 ** rng.uniform(-2, 1, add_size)).astype(np.float32)
            state = add(state, batch, priorities)
            reference.add(batch, priorities)
        reference.assert_matches(state, exact)
        indices = rng.integers(-2, capacity + 2, update_size)
        indices[update_size // 2:] = indices[:update_size - update_size // 2]  # duplicates
        priorities = (10.0 ** rng.uniform(-3, 1.5, update_size)).astype(np.float32)
        state = update(state, jnp.asarray(indices, jnp.int32), priorities)
        reference.update(indices, priorities)
        reference.assert_matches(state, exact)


def test_update_priorities_last_duplicate_wins_and_max_priority_is_running():
    replay = make_prioritised_replay(6, 6, 2, alpha=1.0)
    add = jax.jit(lambda state, batch: replay.add(state, batch))
    state = add(replay.init(ITEM), make_batch(np.random.default_rng(0), 6))
    state = jax.jit(replay.update_priorities)(state, jnp.array([2, 4, 2, 9, -1, 2]),
                                              jnp.array([7.0, 3.0, 0.5, 100.0, 100.0, 2.0]))
    np.testing.assert_array_equal(np.asarray(state.priorities), [1, 1, 2, 1, 3, 1])
    assert state.max_priority == 7.0  # set then overwritten: still counts; 9 and -1 ignored
    state = add(state, make_batch(np.random.default_rng(1), 6))
    np.testing.assert_array_equal(np.asarray(state.priorities), np.full(6, 7.0))


def _sample_counts(replay, state, beta, num_batches):
    sample = jax.jit(jax.vmap(replay.sample, in_axes=(None, 0, None)))
    out = sample(state, jax.random.split(jax.random.key(7), num_batches), beta)
    indices = np.asarray(out.indices).ravel()
    return out, np.bincount(indices, minlength=replay.capacity)


@pytest.mark.parametrize(("alpha", "mu", "b"), [(0.0, 1.0, 0.0), (0.6, 2.0, 0.5), (1.0, 1.0, 0.0)])
def test_sampling_frequencies_match_probabilities(alpha, mu, b):
    capacity, filled = 40, 30
    replay = make_prioritised_replay(capacity, 10, 256, alpha=alpha, mu=mu, b=b)
    rng = np.random.default_rng(3)
    priorities = rng.uniform(0.1, 10, filled).astype(np.float32)
    state, add = replay.init(ITEM), jax.jit(replay.add)
    for start in range(0, filled, 10):
        state = add(state, make_batch(rng, 10), priorities[start:start + 10])
    expected = mu * priorities.astype(np.float64) ** alpha + b
    expected = np.concatenate([expected / expected.sum(), np.zeros(capacity - filled)])
    beta = 0.4
    out, counts = _sample_counts(replay, state, beta, 400)
    assert np.all(np.asarray(out.indices) < filled)
    stat, df = chi2_statistic(counts, expected)
    assert stat < chi2_critical(df), (stat, df)
    indices = np.asarray(out.indices)
    np.testing.assert_allclose(np.asarray(out.probabilities), expected[indices], rtol=1e-5)
    weights = (filled * expected[indices]) ** -beta
    weights /= weights.max(axis=1, keepdims=True)
    np.testing.assert_allclose(np.asarray(out.weights), weights, rtol=1e-5)
    np.testing.assert_array_equal(np.asarray(out.weights).max(axis=1), 1.0)


def test_importance_weights_by_hand():
    replay = make_prioritised_replay(4, 3, 8, alpha=1.0)
    state = jax.jit(replay.add)(replay.init(ITEM), make_batch(np.random.default_rng(0), 3),
                                jnp.array([1.0, 2.0, 4.0]))
    sample = jax.jit(replay.sample)
    expected_p = np.array([1, 2, 4]) / 7
    for beta, expected_w in ((0.5, [1, 0.5 ** 0.5, 0.5]), (1.0, [1, 0.5, 0.25]), (0.0, [1, 1, 1])):
        out = sample(state, jax.random.key(1), jnp.float32(beta))
        indices = np.asarray(out.indices)
        assert set(indices) == {0, 1, 2}  # stratified: 8 strata of 7/8 cover every slot
        np.testing.assert_allclose(np.asarray(out.probabilities), expected_p[indices], rtol=1e-6)
        np.testing.assert_allclose(np.asarray(out.weights), np.array(expected_w)[indices],
                                   rtol=1e-6)
        assert float(jnp.max(out.weights)) == 1.0


@pytest.mark.parametrize(("alpha", "low", "high"), [(1.0, 1e-30, 1e30), (2.0, 1e-30, 1.0)])
def test_sample_never_returns_empty_or_zero_value_slots(alpha, low, high):
    capacity, filled = 64, 20
    replay = make_prioritised_replay(capacity, filled, 64, alpha=alpha)
    priorities = np.full(filled, low, np.float32)
    priorities[[3, 7, 19]] = high  # alpha = 2: 1e-30 ** 2 underflows, most filled slots are 0
    state = jax.jit(replay.add)(replay.init(ITEM), make_batch(np.random.default_rng(0), filled),
                                priorities)
    out, counts = _sample_counts(replay, state, 0.5, 200)
    leaves = tree_leaves(state, capacity)
    assert np.all(counts[filled:] == 0) and np.all(leaves[np.nonzero(counts)[0]] > 0)
    assert np.all(np.isfinite(np.asarray(out.weights)))
    assert set(np.nonzero(counts)[0]) == {3, 7, 19}


@pytest.mark.parametrize(("top_log2", "steps"), [(DEFAULT_TOP, 10_000), (4, 2_000)])
def test_millions_of_updates_do_not_drift(top_log2, steps, monkeypatch):
    """2.56M + 0.5M updates of priorities over 40 orders of magnitude, then exact sums."""
    monkeypatch.setattr(sum_tree, "TOP_LOG2", top_log2)
    capacity, per_step = 1000, 256
    replay = make_prioritised_replay(capacity, capacity, 256, alpha=1.0)
    state = jax.jit(lambda state, batch: replay.add(state, batch))(
        replay.init(ITEM), make_batch(np.random.default_rng(0), capacity))

    def step(state, key):
        index_key, priority_key = jax.random.split(key)
        indices = jax.random.randint(index_key, (per_step,), 0, capacity)
        priorities = 10.0 ** jax.random.uniform(priority_key, (per_step,), minval=-20,
                                                maxval=20)
        return replay.update_priorities(state, indices, priorities), None

    state, _ = jax.jit(lambda s, k: jax.lax.scan(step, s, jax.random.split(k, steps)))(
        state, jax.random.key(0))
    leaves = tree_leaves(state, capacity).astype(np.float64)
    np.testing.assert_allclose(float(state.sum_tree[1]), leaves.sum(), rtol=1e-5)
    np.testing.assert_array_equal(tree_leaves(state, capacity), np.asarray(state.priorities))
    assert_tree_consistent(state.sum_tree, capacity)
    out, counts = _sample_counts(replay, state, 0.4, 20)
    assert np.all(leaves[np.nonzero(counts)[0]] > 0)


def test_uniform_replay_has_the_same_interface():
    capacity, filled = 40, 30
    replay = make_uniform_replay(capacity, 10, 256)
    assert (replay.prioritised, replay.capacity, replay.add_batch_size) == (False, 40, 10)
    reference = ReferenceReplay(capacity, 0.0, 1.0, 0.0)
    rng = np.random.default_rng(4)
    state = replay.init(ITEM)
    assert isinstance(state, ReplayState)
    add = jax.jit(replay.add)
    for step in range(7):  # wraps around
        batch = make_batch(rng, 10)
        state = add(state, batch, np.full(10, step + 0.5, np.float32))
        reference.add(batch, np.full(10, step + 0.5, np.float32))
    for name, stored in reference.experience.items():
        np.testing.assert_array_equal(np.asarray(state.experience[name]), stored)
    assert (int(state.insert_position), int(state.size)) == (30, 40)
    assert state.max_priority == 6.5
    state = jax.jit(replay.update_priorities)(state, jnp.array([1, 2, 99]),
                                              jnp.array([3.0, 9.0, 50.0]))
    assert state.max_priority == 9.0

    partial = replay.init(ITEM)
    for _ in range(3):
        partial = add(partial, make_batch(rng, 10), np.ones(10, np.float32))
    out, counts = _sample_counts(replay, partial, 0.4, 100)
    assert isinstance(out, ReplaySample)
    assert np.all(np.asarray(out.indices) < filled)
    np.testing.assert_array_equal(np.asarray(out.weights), 1.0)
    np.testing.assert_allclose(np.asarray(out.probabilities), 1 / filled)
    uniform = np.concatenate([np.full(filled, 1 / filled), np.zeros(capacity - filled)])
    stat, df = chi2_statistic(counts, uniform)
    assert stat < chi2_critical(df), (stat, df)
    np.testing.assert_array_equal(np.asarray(out.experience["obs"]),
                                  np.asarray(partial.experience["obs"])[np.asarray(out.indices)])


def test_select_by_priority():
    select = jax.jit(jax.vmap(select_by_priority, in_axes=(0, None, None, None)),
                     static_argnums=2)
    keys = jax.random.split(jax.random.key(5), 20_000)

    rng = np.random.default_rng(5)
    priorities = rng.uniform(0.1, 5, 50).astype(np.float32)
    drawn = np.asarray(select(keys[:300], priorities, 20, 0.6))
    assert drawn.shape == (300, 20) and drawn.dtype == np.int32
    assert all(len(set(row)) == 20 for row in drawn)

    huge = np.ones(50, np.float32)
    huge[17] = 1e30
    assert np.all(np.asarray(select(keys[:300], huge, 20, 1.0))[:, 0] == 17)

    priorities = np.array([0.0, 0.5, 1, 2, 4, 0, 3], np.float32)
    alpha = 0.7
    everything = np.asarray(select(keys, priorities, 7, alpha))
    expected = np.where(priorities > 0, priorities.astype(np.float64) ** alpha, 0)
    stat, df = chi2_statistic(np.bincount(everything[:, 0], minlength=7),
                              expected / expected.sum())
    assert stat < chi2_critical(df), (stat, df)
    assert np.all(np.sort(everything, axis=1) == np.arange(7))  # num_keep == S: a permutation
    assert np.all(np.sort(everything[:, :5], axis=1) == [1, 2, 3, 4, 6])  # zeros come last
    assert {tuple(row) for row in everything[:, 5:]} == {(0, 5), (5, 0)}
    uniform = np.asarray(select(keys[:2000], priorities, 7, 0.0))[:, 0]
    stat, df = chi2_statistic(np.bincount(uniform, minlength=7), (priorities > 0) / 5)
    assert stat < chi2_critical(df), (stat, df)

    with pytest.raises(ValueError, match="num_keep"):
        select_by_priority(keys[0], priorities, 8, 1.0)
    with pytest.raises(ValueError, match="num_keep"):
        select_by_priority(keys[0], priorities, 0, 1.0)
    with pytest.raises(ValueError, match="alpha"):
        select_by_priority(keys[0], priorities, 2, -1.0)


@pytest.mark.parametrize(("kwargs", "name"), [
    ({"capacity": 0}, "capacity"),
    ({"capacity": 2.5}, "capacity"),
    ({"add_batch_size": 0}, "add_batch_size"),
    ({"add_batch_size": 11}, "add_batch_size"),
    ({"sample_batch_size": 0}, "sample_batch_size"),
    ({"alpha": -0.1}, "alpha"),
    ({"alpha": math.nan}, "alpha"),
    ({"mu": 0.0}, "mu"),
    ({"mu": 1e-50}, "mu and b"),
    ({"mu": 1e39}, "mu and b"),
    ({"b": -1.0}, "b"),
    ({"b": math.inf}, "b"),
])
def test_bad_arguments_raise_value_error_naming_them(kwargs, name):
    args = {"capacity": 10, "add_batch_size": 2, "sample_batch_size": 4, **kwargs}
    with pytest.raises(ValueError, match=name):
        make_prioritised_replay(**args)
    if not {"alpha", "mu", "b"} & set(kwargs):
        with pytest.raises(ValueError, match=name):
            make_uniform_replay(**args)


def test_bad_shapes_raise_value_error():
    replay = make_prioritised_replay(10, 2, 4)
    state = replay.init(ITEM)
    with pytest.raises(ValueError, match="add_batch_size"):
        replay.add(state, make_batch(np.random.default_rng(0), 3))
    with pytest.raises(ValueError, match="indices and priorities"):
        replay.update_priorities(state, jnp.zeros(3, jnp.int32), jnp.ones(2))


@pytest.mark.parametrize("factory", [make_prioritised_replay, make_uniform_replay])
def test_functions_compile_once(factory):
    replay = factory(16, 4, 8)
    add = jax.jit(chex.assert_max_traces(replay.add, n=1), donate_argnums=0)
    sample = jax.jit(chex.assert_max_traces(replay.sample, n=1))
    update = jax.jit(chex.assert_max_traces(replay.update_priorities, n=1), donate_argnums=0)
    rng = np.random.default_rng(0)
    state = replay.init(ITEM)
    for step in range(6):
        state = add(state, make_batch(rng, 4), rng.uniform(0.5, 2, 4).astype(np.float32))
        out = sample(state, jax.random.key(step), 0.1 * step)
        state = update(state, out.indices, rng.uniform(0.5, 2, 8).astype(np.float32))
    assert int(state.size) == 16
