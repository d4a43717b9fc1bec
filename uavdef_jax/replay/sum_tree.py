"""A functional sum tree over a flat float32 array.

Layout, for `capacity` slots: the tree has `L = num_leaves(capacity)` leaves (the next power of
two >= capacity), depth `D = log2(L)`, and is a float32 array of shape [2 * L]. Element 1 is
the root, node `n` has the children `2n` and `2n + 1`, and slot `i`'s leaf is node `L + i`; the
nodes at height `h` (leaves at height 0, the root at height D) are the contiguous range
`[L >> h, 2 * (L >> h))`. Element 0 is unused and stays 0. Leaves past `capacity` stay 0.

Every internal node is stored as the float32 sum `left + right` of its two children and is
recomputed from them whenever a leaf below it changes, from the leaves up; no node is ever
updated by adding a delta. Hence the tree cannot drift however many updates it sees, a node
whose subtree is all zero is exactly 0, and recomputing any node whose children are final
leaves it unchanged. Pairwise sums of an aligned block of nodes reproduce the stored nodes
above it bit for bit.

The tree splits at height `b = max(D - TOP_LOG2, 0)`. The "top part", every node above height
b (elements [1, 2**(D - b)), at most 2**TOP_LOG2 - 1 nodes), is rebuilt wholesale after each
batch of writes, from the 2**(D - b) nodes at height b, as one vectorised pairwise reduction;
writes only maintain the b lowest heights themselves. That is cheaper on XLA:CPU than walking
K paths through the top: a gather from or scatter into the whole tree (8 MiB at 2**20 slots)
is split over threads with a hand-off per op, and every op outside a loop costs a dispatch,
while a loop of scalar slice/update pairs costs about 10 ns a step. Every function is pure
and jit/scan-friendly; shapes are static, positions may be traced.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

TOP_LOG2 = 14  # the top part: at most 2**14 - 1 nodes, rebuilt from 2**14 (64 KiB)


def num_leaves(capacity: int) -> int:
    """The number of leaves of the tree for `capacity` slots: the next power of two."""
    if capacity < 1:
        raise ValueError(f"capacity must be >= 1, got {capacity}")
    return 1 << (capacity - 1).bit_length()


def ring_slots(start: jax.Array, count: int, capacity: int) -> jax.Array:
    """The `count` ring-buffer slots from `start` on, wrapping at `capacity`: int32 [count]."""
    return (start + jnp.arange(count, dtype=jnp.int32)) % capacity


def init(capacity: int) -> jax.Array:
    """An all-zero tree for `capacity` slots: float32 [2 * num_leaves(capacity)]."""
    return jnp.zeros(2 * num_leaves(capacity), jnp.float32)


def total(tree: jax.Array) -> jax.Array:
    """The root: the float32 sum of every leaf, shape []."""
    return tree[1]


def leaves(tree: jax.Array, capacity: int) -> jax.Array:
    """The leaf values of slots 0..capacity-1, float32 [capacity]."""
    size = tree.shape[0] // 2
    return lax.slice(tree, (size,), (size + capacity,))


def _split(tree: jax.Array) -> tuple[int, int, int]:
    """(L, D, b): leaves, depth, and the height b below which writes maintain the tree."""
    size = tree.shape[0] // 2
    depth = size.bit_length() - 1
    return size, depth, max(depth - TOP_LOG2, 0)


def _pairwise_sums(nodes: jax.Array) -> list[jax.Array]:
    """[..., 2**k] -> the k + 1 levels of pairwise sums [..., 2**k], ..., [..., 1]."""
    sums = [nodes]
    while sums[-1].shape[-1] > 1:
        sums.append(sums[-1][..., 0::2] + sums[-1][..., 1::2])
    return sums


def rebuild_top(tree: jax.Array) -> jax.Array:
    """`tree` with every node above height b recomputed from the nodes at height b.

    One slice of the 2**(D - b) nodes at height b, their pairwise sums up to the root (about
    2**TOP_LOG2 additions), and one contiguous update of elements [0, 2**(D - b)).
    """
    size, _, low = _split(tree)
    first = size >> low  # the nodes at height b are [first, 2 * first)
    sums = _pairwise_sums(lax.slice(tree, (first,), (2 * first,)))
    top = jnp.concatenate([jnp.zeros(1, tree.dtype), *reversed(sums[1:])])
    return lax.dynamic_update_slice(tree, top, (0,))


def set_run(tree: jax.Array, start: jax.Array, values: jax.Array, capacity: int) -> jax.Array:
    """Write `values` [n] to the cyclic run of slots `(start + j) % capacity`, j < n.

    `start` (int32 scalar, may be traced) must lie in [0, capacity) and n <= capacity (both
    static). The leaves are scattered; then, at each height up to b, the parents of the run are
    recomputed from their children. The run is one contiguous range of slots, or two (from
    `start` to the end and from 0) when it wraps, so the touched parents at height h lie in two
    windows of width min((n - 1) // 2**h + 2, L // 2**h), one at the parent of `start` and one
    at 0 (harmless when the run does not wrap), each one contiguous slice and update: about 4n
    node sums, not n per height. Then `rebuild_top`.
    """
    size, _, low = _split(tree)
    n = values.shape[0]
    slots = ring_slots(start, n, capacity)
    tree = tree.at[size + slots].set(values.astype(tree.dtype), unique_indices=True)
    for height in range(1, low + 1):
        level_size = size >> height  # the nodes at this height are [level_size, 2 * level_size)
        width = min(((n - 1) >> height) + 2, level_size)
        for first in (start >> height, jnp.int32(0)):
            first = level_size + jnp.minimum(first, level_size - width)
            children = lax.dynamic_slice(tree, (2 * first,), (2 * width,)).reshape(width, 2)
            tree = lax.dynamic_update_slice(tree, children[:, 0] + children[:, 1], (first,))
    return rebuild_top(tree)


def write_leaf(tree: jax.Array, slot: jax.Array, value: jax.Array) -> jax.Array:
    """Set one leaf (int32 scalar slot in [0, L), scalar value) and recompute its ancestors up
    to height b, as scalar slice/update pairs. Call `rebuild_top` after a batch of these."""
    size, _, low = _split(tree)
    leaf = size + slot
    tree = lax.dynamic_update_index_in_dim(tree, value.astype(tree.dtype), leaf, 0)
    for height in range(1, low + 1):
        node = leaf >> height
        children = lax.dynamic_slice(tree, (2 * node,), (2,))
        tree = lax.dynamic_update_index_in_dim(tree, children[0] + children[1], node, 0)
    return tree


def set_leaves(tree: jax.Array, indices: jax.Array, values: jax.Array,
               valid: jax.Array | None = None) -> jax.Array:
    """Write leaf `values` [K] to slots `indices` [K] (in [0, L) where valid), in array order.

    `valid` [K] bool (default all True): False entries are ignored (their index may be
    anything). For a slot written several times the last valid write wins: a `lax.fori_loop`
    applies the writes in order with `write_leaf` (a later write below a shared low ancestor
    recomputes it again, so each ends up the sum of its final children), then `rebuild_top`.
    """
    size = tree.shape[0] // 2
    if valid is None:
        valid = jnp.ones(indices.shape, bool)
    slots = jnp.clip(jnp.where(valid, indices, 0), 0, size - 1).astype(jnp.int32)

    def write(k, tree):
        old = lax.dynamic_index_in_dim(tree, size + slots[k], keepdims=False)
        return write_leaf(tree, slots[k], jnp.where(valid[k], values[k], old))

    return rebuild_top(lax.fori_loop(0, slots.shape[0], write, tree))


def find(tree: jax.Array, targets: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The slots whose cumulative-sum interval contains each target, and their leaf values.

    `targets` [S] float32 are clamped to [0, nextafter(total, 0)]. At each node the descent
    goes left when `target < left` or `right == 0`, else subtracts `left` and goes right: it
    only ever steps to a child with a positive value, so (when the total is positive) every
    returned slot has a positive leaf, whatever the float32 rounding. One `lax.fori_loop` over
    the D heights, one [S, 2] gather of child pairs each (measured faster on CPU, per call and
    inside a loop, than descending the top on a copy and the bottom on gathered leaf blocks).
    Returns (slots [S] int32, leaf values [S] float32).
    """
    size, depth, _ = _split(tree)
    root = total(tree)
    target = jnp.clip(targets.astype(tree.dtype), 0, jnp.nextafter(root, jnp.zeros_like(root)))
    pairs = tree.reshape(-1, 2)  # row n: the children of node n

    def descend(_, carry):
        node, target, _ = carry
        children = pairs[node]
        left, right = children[..., 0], children[..., 1]
        go_right = (target >= left) & (right > 0)
        return (2 * node + go_right.astype(jnp.int32), jnp.where(go_right, target - left, target),
                jnp.where(go_right, right, left))

    start = (jnp.ones(targets.shape, jnp.int32), target, jnp.broadcast_to(root, targets.shape))
    node, _, value = lax.fori_loop(0, depth, descend, start)
    return node - size, value
