"""The replay buffer: a ring of :class:`ipblr_jax.agents.base.Batch` rows, written one
transition at a time, and the two ways the program samples it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

from ipblr_jax.agents.base import Batch


def write(buffer: Batch, index, transition: Batch) -> Batch:
    """``buffer`` with row ``index`` set to ``transition``."""
    return jax.tree.map(lambda b, x: b.at[index].set(x), buffer, transition)


def sample_minibatch(buffer: Batch, filled, key, size: int) -> Batch:
    """``size`` rows drawn uniformly with replacement from the first ``filled``.

    ``randint``, never a permutation: the minibatch is the hot path of every step.
    """
    index = jax.random.randint(key, (size,), 0, filled)
    return jax.tree.map(lambda b: b[index], buffer)


def sample_training_set(
    buffer: Batch, filled, key, size: int
) -> tuple[Batch, jax.Array]:
    """``size`` distinct transitions, uniform over the filled part of the buffer, and
    ``valid [size]``: False on the rows drawn from the unfilled part, which only
    happens while ``filled < size`` (the training set is then the whole filled part)."""
    capacity = buffer.reward.shape[0]
    noise = jax.random.uniform(key, (capacity,))
    noise = jnp.where(jnp.arange(capacity) < filled, noise, 2.0)
    _, index = lax.top_k(-noise, size)
    return jax.tree.map(lambda b: b[index], buffer), index < filled
