"""Hand tables for ``td_targets`` (paper eq 4): ``y = r + gamma (1 - term) max q``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ipblr_jax import td_targets

# Four transitions, two actions. Row 1 ends in a terminal state; row 3 hit the time
# limit (truncated, not terminated), so it must still bootstrap from its final state.
REWARD = np.array([1.0, 0.0, -1.0, 2.5], np.float32)
TERMINATED = np.array([False, True, False, False])
TRUNCATED = np.array([False, False, False, True])
NEXT_Q = np.array([[1.0, 3.0], [5.0, 2.0], [-4.0, -2.0], [0.5, 0.25]], np.float32)

TABLES = {
    # gamma: targets worked out by hand (max over actions: 3, 5, -2, 0.5).
    0.9: [1 + 0.9 * 3, 0.0, -1 + 0.9 * -2, 2.5 + 0.9 * 0.5],  # 3.7, 0, -2.8, 2.95
    0.0: [1.0, 0.0, -1.0, 2.5],  # gamma = 0: the reward alone
    1.0: [1 + 3, 0.0, -1 - 2, 2.5 + 0.5],  # gamma = 1: undiscounted
}


@pytest.mark.parametrize("gamma", list(TABLES))
def test_hand_table(gamma):
    y = td_targets(REWARD, TERMINATED, gamma, NEXT_Q)
    np.testing.assert_allclose(y, TABLES[gamma], rtol=1e-6)
    assert y.shape == (4,) and y.dtype == jnp.float32


def test_truncated_rows_bootstrap_and_terminated_rows_do_not():
    y = td_targets(REWARD, TERMINATED, 0.9, NEXT_Q)
    assert y[3] == pytest.approx(2.5 + 0.9 * 0.5)  # truncated: bootstraps
    assert y[1] == 0.0  # terminated: reward only, whatever next_q holds
    # Passing ``terminated | truncated`` (the old gym "done") would be the bug.
    wrong = td_targets(REWARD, TERMINATED | TRUNCATED, 0.9, NEXT_Q)
    assert wrong[3] == pytest.approx(2.5) and wrong[3] != y[3]


def test_negative_values_take_the_max_not_the_largest_magnitude():
    next_q = np.array([[-10.0, -0.5, -3.0]], np.float32)
    y = td_targets(np.array([-1.0]), np.array([0.0]), 0.5, next_q)
    np.testing.assert_allclose(y, [-1.0 + 0.5 * -0.5])


def test_bool_int_and_float_terminated_agree():
    expected = td_targets(REWARD, TERMINATED, 0.9, NEXT_Q)
    for terminated in (TERMINATED.astype(np.float32), TERMINATED.astype(np.int32)):
        np.testing.assert_array_equal(
            td_targets(REWARD, terminated, 0.9, NEXT_Q), expected
        )


def test_dtypes_are_promoted_to_at_least_float32():
    y = td_targets(
        np.array([1, 2]), np.array([0, 1]), 0.5, jnp.ones((2, 3), jnp.bfloat16)
    )
    assert y.dtype == jnp.float32
    np.testing.assert_array_equal(y, [1.5, 2.0])


def test_traced_gamma_under_jit_and_vmap():
    jitted = jax.jit(td_targets)
    np.testing.assert_allclose(
        jitted(REWARD, TERMINATED, np.float32(0.9), NEXT_Q), TABLES[0.9], rtol=1e-6
    )
    gammas = np.array(list(TABLES), np.float32)
    batched = jax.vmap(td_targets, in_axes=(None, None, 0, None))(
        REWARD, TERMINATED, gammas, NEXT_Q
    )
    np.testing.assert_allclose(batched, np.array(list(TABLES.values())), rtol=1e-6)


BAD_SHAPES = {
    "next-q-rank-1": (dict(next_q=np.zeros(4)), "next_q must be"),
    "next-q-rank-3": (dict(next_q=np.zeros((4, 2, 1))), "next_q must be"),
    "reward-length": (dict(reward=np.zeros(3)), "reward must have shape"),
    "reward-2d": (dict(reward=np.zeros((4, 1))), "reward must have shape"),
    "terminated-length": (dict(terminated=np.zeros(5)), "terminated must have shape"),
    "gamma-vector": (dict(gamma=np.ones(4)), "gamma must be a scalar"),
}


@pytest.mark.parametrize("case", list(BAD_SHAPES))
def test_shape_errors_name_the_argument(case):
    changes, message = BAD_SHAPES[case]
    kwargs = dict(reward=REWARD, terminated=TERMINATED, gamma=0.9, next_q=NEXT_Q)
    with pytest.raises(ValueError, match=message):
        td_targets(**{**kwargs, **changes})
