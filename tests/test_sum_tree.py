"""The sum tree against a float32 NumPy rebuild: run writes, scattered writes, the descent."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.replay import sum_tree

# The default, where these small trees are rebuilt whole after each write, and 3, which makes
# writes maintain the lowest heights (windows, scalar loops, leaf blocks) on small trees.
TOP_LOG2 = [sum_tree.TOP_LOG2, 3]


@pytest.fixture(params=TOP_LOG2, ids=lambda v: f"top{v}")
def top_log2(request, monkeypatch):
    monkeypatch.setattr(sum_tree, "TOP_LOG2", request.param)
    return request.param


def rebuild(leaves: np.ndarray, num_leaves: int) -> np.ndarray:
    """The tree of `leaves` built bottom-up in float32, node by node."""
    tree = np.zeros(2 * num_leaves, np.float32)
    tree[num_leaves:num_leaves + len(leaves)] = leaves
    for node in range(num_leaves - 1, 0, -1):
        tree[node] = tree[2 * node] + tree[2 * node + 1]
    return tree


def assert_consistent(tree, capacity: int) -> None:
    """Every internal node is the exact float32 sum of its children; padding leaves are 0."""
    tree = np.asarray(tree)
    size = tree.shape[0] // 2
    assert tree.dtype == np.float32 and tree[0] == 0
    np.testing.assert_array_equal(tree[1:size], tree[2:2 * size:2] + tree[3:2 * size:2])
    assert np.all(tree[size + capacity:] == 0)


def test_layout():
    assert [sum_tree.num_leaves(c) for c in (1, 2, 3, 37, 64, 1000)] == [1, 2, 4, 64, 64, 1024]
    assert sum_tree.init(37).shape == (128,)
    with pytest.raises(ValueError, match="capacity"):
        sum_tree.num_leaves(0)


@pytest.mark.parametrize(("capacity", "run"), [(37, 5), (37, 37), (1000, 300), (1, 1), (64, 64)])
def test_set_run_matches_rebuild_with_wrap_around(top_log2, capacity, run):
    rng = np.random.default_rng(capacity + run)
    set_run = jax.jit(lambda tree, start, values: sum_tree.set_run(tree, start, values, capacity))
    tree, leaves, start = sum_tree.init(capacity), np.zeros(capacity, np.float32), 0
    for _ in range(2 * capacity // run + 2):  # wraps at least twice
        values = rng.uniform(0.1, 10, run).astype(np.float32)
        tree = set_run(tree, jnp.int32(start), values)
        leaves[(start + np.arange(run)) % capacity] = values
        start = (start + run) % capacity
        np.testing.assert_array_equal(np.asarray(tree), rebuild(leaves, len(tree) // 2))
    assert_consistent(tree, capacity)


@pytest.mark.parametrize("capacity", [37, 1000])
def test_set_leaves_applies_writes_in_order(top_log2, capacity):
    rng = np.random.default_rng(capacity)
    set_leaves = jax.jit(sum_tree.set_leaves)
    leaves = rng.uniform(0.1, 10, capacity).astype(np.float32)
    tree = jnp.asarray(rebuild(leaves, sum_tree.num_leaves(capacity)))
    for _ in range(6):
        indices = rng.integers(-3, capacity + 3, 24)
        indices[8:12] = indices[0]  # duplicates: the last valid write must win
        indices[20] = indices[2]
        valid = (indices >= 0) & (indices < capacity)
        valid[3] = False  # an in-range write marked invalid is ignored too
        values = rng.uniform(0.1, 10, 24).astype(np.float32)
        tree = set_leaves(tree, jnp.asarray(indices, jnp.int32), values, jnp.asarray(valid))
        for index, value, ok in zip(indices, values, valid, strict=True):
            if ok:
                leaves[index] = value
        np.testing.assert_array_equal(np.asarray(tree), rebuild(leaves, len(tree) // 2))


@pytest.mark.parametrize("capacity", [1, 37, 1000])
def test_find_matches_cumulative_sums(top_log2, capacity):
    rng = np.random.default_rng(capacity)
    leaves = rng.uniform(0.1, 10, capacity).astype(np.float32)
    leaves[rng.random(capacity) < 0.3] = 0
    leaves[0] = 1
    tree = jnp.asarray(rebuild(leaves, sum_tree.num_leaves(capacity)))
    total = float(tree[1])
    targets = rng.uniform(0, total, 4000).astype(np.float32)
    found, values = map(np.asarray, jax.jit(sum_tree.find)(tree, targets))
    bounds = np.cumsum(leaves.astype(np.float64))
    expected = np.searchsorted(bounds, targets, side="right")
    clear = np.min(np.abs(targets[:, None] - bounds[None, :]), axis=1) > 1e-4 * total
    np.testing.assert_array_equal(found[clear], expected[clear])
    assert np.all(leaves[found] > 0)
    np.testing.assert_array_equal(values, leaves[found])


def test_find_only_reaches_positive_leaves_in_adversarial_trees(top_log2):
    capacity = 100
    leaves = np.zeros(capacity, np.float32)
    leaves[:60:2], leaves[1:60:2] = 1e30, 1e-30  # huge next to tiny, zeros after slot 59
    leaves[10:20] = 0
    tree = jnp.asarray(rebuild(leaves, sum_tree.num_leaves(capacity)))
    total = tree[1]
    edges = jnp.array([0.0, -1.0, total, jnp.nextafter(total, 0), jnp.nextafter(total, jnp.inf),
                       2 * total, jnp.inf, 1e-30, 1e30])
    targets = jnp.concatenate([edges, jax.random.uniform(jax.random.key(0), (5000,)) * total])
    found, values = map(np.asarray, jax.jit(sum_tree.find)(tree, targets))
    assert np.all(found < 60) and np.all(leaves[found] > 0)
    np.testing.assert_array_equal(values, leaves[found])
    assert found[0] == found[1] == 0 and found[3] in (58, 59)  # bottom and very top of the total
