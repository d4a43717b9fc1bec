"""n-step transitions against hand-computed returns, at and away from episode ends."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from uavdef_jax.training.nstep import Step, n_step_transition, one_step_transition, push

GAMMA = 0.5


def _steps(rewards, done, terminated):
    """A window [n, 1] of one UAV: obs_k = [k], next_obs_k = [10 + k]."""
    n = len(rewards)
    column = lambda values: jnp.asarray(values, jnp.float32)[:, None]  # noqa: E731
    return Step(obs=jnp.arange(n, dtype=jnp.float32)[:, None, None],
                action=jnp.zeros((n, 1, 2)), reward=column(rewards),
                next_obs=10.0 + jnp.arange(n, dtype=jnp.float32)[:, None, None],
                terminated=column(terminated), done=column(done))


@pytest.mark.parametrize(("done", "terminated", "reward", "next_obs", "discount"), [
    ([0, 0, 0], [0, 0, 0], 1 + 0.5 * 2 + 0.25 * 4, 12.0, 0.125),  # no end: bootstrap 3 ahead
    ([0, 1, 0], [0, 1, 0], 1 + 0.5 * 2, 11.0, 0.0),  # terminated at step 2: no bootstrap
    ([0, 1, 0], [0, 0, 0], 1 + 0.5 * 2, 11.0, 0.25),  # timeout at step 2: pre-reset obs
    ([1, 0, 0], [1, 0, 0], 1.0, 10.0, 0.0),  # ends at once
    ([0, 0, 1], [0, 0, 1], 1 + 0.5 * 2 + 0.25 * 4, 12.0, 0.0),  # terminated at the last step
])
def test_n_step_transition_by_hand(done, terminated, reward, next_obs, discount):
    transition = n_step_transition(_steps([1.0, 2.0, 4.0], done, terminated), GAMMA)
    assert float(transition.reward[0]) == pytest.approx(reward)
    assert float(transition.next_obs[0, 0]) == next_obs
    assert float(transition.discount[0]) == pytest.approx(discount)
    assert float(transition.obs[0, 0]) == 0.0


def test_one_step_is_n_step_with_a_window_of_one():
    steps = _steps([3.0], [1], [0])
    one = one_step_transition(Step(*[x[0] for x in steps]), GAMMA)
    window = n_step_transition(steps, GAMMA)
    for a, b in zip(one, window, strict=True):
        if a is None:  # the neighbour fields, set only for a critic of the neighbours' actions
            assert b is None
        else:
            np.testing.assert_allclose(a, b)
    assert float(one.discount[0]) == GAMMA  # a timeout still bootstraps


def test_push_drops_the_oldest_step():
    window = _steps([1.0, 2.0, 4.0], [0, 0, 0], [0, 0, 0])
    newest = Step(*[x[0] * 0 + 7.0 for x in window])
    pushed = push(window, newest)
    np.testing.assert_array_equal(pushed.reward[:, 0], [2.0, 4.0, 7.0])
    np.testing.assert_array_equal(pushed.obs[:, 0, 0], [1.0, 2.0, 7.0])
