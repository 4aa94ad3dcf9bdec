"""TD targets for the BLR head (paper eq 4), pure JAX.

Dimension letters: ``N`` batch, ``A`` actions.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike


def td_targets(
    reward: ArrayLike, terminated: ArrayLike, gamma: ArrayLike, next_q: ArrayLike
) -> jax.Array:
    """One-step Q-learning targets, paper eq (4) and Algorithm 1 line 11.

    ``y = r + gamma * (1 - terminated) * max_a next_q[a]``. Only ``terminated`` (a true
    terminal state) zeroes the bootstrap: a time-limit truncation bootstraps from the
    final observation's values, so pass ``terminated``, never
    ``terminated | truncated``.

    Args:
        reward: ``[N]`` rewards ``r_t``.
        terminated: ``[N]`` 1 (or True) where ``s_{t+1}`` is terminal.
        gamma: scalar discount.
        next_q: ``[N, A]`` values at ``s_{t+1}``, e.g. ``m_a^T phi_{theta^-}(s_{t+1})``.

    Returns:
        ``[N]`` the targets, in the dtype of ``next_q`` (at least float32).
    """
    next_q = jnp.asarray(next_q)
    if next_q.ndim != 2:
        raise ValueError(f"next_q must be [N, A], got shape {next_q.shape}")
    num_rows = next_q.shape[0]
    for name, value in (("reward", reward), ("terminated", terminated)):
        if jnp.shape(value) != (num_rows,):
            raise ValueError(
                f"{name} must have shape ({num_rows},) for next_q of shape "
                f"{next_q.shape}, got {jnp.shape(value)}"
            )
    if jnp.shape(gamma) != ():
        raise ValueError(f"gamma must be a scalar, got shape {jnp.shape(gamma)}")
    dtype = jnp.result_type(next_q.dtype, jnp.float32)
    chex.assert_rank(next_q, 2)
    continues = 1 - jnp.asarray(terminated).astype(dtype)
    bootstrap = jnp.max(next_q.astype(dtype), axis=-1)
    return (
        jnp.asarray(reward, dtype) + jnp.asarray(gamma, dtype) * continues * bootstrap
    )
