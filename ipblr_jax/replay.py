"""The replay buffer: a ring of an agent's rows (a pytree of ``[size, ...]`` arrays:
:class:`ipblr_jax.agents.base.Batch`, or an agent's own rows that begin with its
fields), written one row at a time, and the two ways the program samples it."""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
from jax import lax

Rows = Any  # a pytree of [size, ...] rows: a Batch or an agent's own


def write(buffer: Rows, index, transition: Rows) -> Rows:
    """``buffer`` with row ``index`` set to ``transition``."""
    return jax.tree.map(lambda b, x: b.at[index].set(x), buffer, transition)


def sample_minibatch(buffer: Rows, filled, key, size: int) -> Rows:
    """``size`` rows drawn uniformly with replacement from the first ``filled``.

    ``randint``, never a permutation: the minibatch is the hot path of every step.
    """
    index = jax.random.randint(key, (size,), 0, filled)
    return jax.tree.map(lambda b: b[index], buffer)


def sample_training_set(buffer: Rows, filled, key, size: int) -> tuple[Rows, jax.Array]:
    """``size`` distinct transitions, uniform over the filled part of the buffer, and
    ``valid [size]``: False on the rows drawn from the unfilled part, which only
    happens while ``filled < size`` (the training set is then the whole filled part)."""
    capacity = buffer.reward.shape[0]
    noise = jax.random.uniform(key, (capacity,))
    noise = jnp.where(jnp.arange(capacity) < filled, noise, 2.0)
    _, index = lax.top_k(-noise, size)
    return jax.tree.map(lambda b: b[index], buffer), index < filled
