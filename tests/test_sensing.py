"""Neighbour selection: both algorithms agree, including ties and tiny swarms."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.env import sensing


def _sq_dist(pos):
    x, y = pos[:, 0], pos[:, 1]
    d = (x[:, None] - x[None, :]) ** 2 + (y[:, None] - y[None, :]) ** 2
    return jnp.where(jnp.eye(pos.shape[0], dtype=bool), jnp.inf, d)


@pytest.mark.parametrize("num_uavs", [1, 2, 3, 4, 5, 9, 16])
def test_ranking_and_repeated_min_pick_the_same_neighbours(num_uavs):
    for trial in range(12):
        pos = jax.random.uniform(jax.random.key(trial), (num_uavs, 2)) * 10.0
        if trial % 3 == 0:
            pos = jnp.round(pos)  # many ties
        if trial % 4 == 0:
            pos = jnp.zeros((num_uavs, 2))  # all coincident
        d = _sq_dist(pos)
        rank_idx, rank_valid = map(np.asarray, sensing._nearest_by_ranking(d, 3))
        min_idx, min_valid = map(np.asarray, sensing._nearest_by_repeated_min(d, 3))
        np.testing.assert_array_equal(rank_valid, min_valid)
        np.testing.assert_array_equal(rank_idx[rank_valid], min_idx[min_valid])
        assert rank_valid.sum(axis=1).tolist() == [min(3, num_uavs - 1)] * num_uavs


def test_neighbours_are_nearest_first_and_ties_go_to_the_lower_index():
    pos = jnp.array([[0.0, 0.0], [2.0, 0.0], [-2.0, 0.0], [0.0, 1.0], [5.0, 5.0]])
    indices, valid = sensing.nearest_neighbours(pos, 3)
    assert np.asarray(valid).all()
    # UAV 0: UAV 3 at distance 1, then UAVs 1 and 2 tied at distance 2 (lower index first).
    assert np.asarray(indices[0]).tolist() == [3, 1, 2]
