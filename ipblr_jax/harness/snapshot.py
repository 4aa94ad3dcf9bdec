"""A run's device state as flat, named NumPy arrays, and back.

The names are the pytree paths (``state/agent/...``, ``state/buffer/...``); PRNG keys
are stored as their raw key data. With several processes each holds its own rows of
the leading point axis, recorded in a ``layout`` row: process, processes, first and
end row.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ipblr_jax.config import default_hparams
from ipblr_jax.harness import distributed
from ipblr_jax.harness.history import History
from ipblr_jax.train import Setup

BUFFER = "state/buffer/"  # the replay buffer's entries, left out of a finished run
HISTORY = "history/"


def is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def named_leaves(tree, prefix: str) -> dict:
    paths, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {
        f"{prefix}/{jax.tree_util.keystr(path, simple=True, separator='/')}": leaf
        for path, leaf in paths
    }


def state_arrays(state, keep_buffer: bool, gather: bool) -> dict[str, np.ndarray]:
    """The device state's leaves by name: this process's rows, or all (``gather``)."""
    out = {}
    for name, x in named_leaves(state, "state").items():
        if not keep_buffer and name.startswith(BUFFER):
            continue
        x = jax.random.key_data(x) if is_key(x) else x
        out[name] = np.asarray(
            distributed.to_host(x) if gather else distributed.local_part(x)
        )
    return out


def layout_row(sharding, padded: int) -> np.ndarray:
    """``[process, processes, first row, end row]`` of this process's points."""
    rows = distributed.local_rows(sharding, padded)
    return np.array(
        [jax.process_index(), jax.process_count(), rows.start, rows.stop], np.int64
    )


def check_layout(saved, here: np.ndarray, padded: int) -> None:
    """``ValueError`` unless the ``saved`` layout row is ``here``.

    A ``saved`` of None stands for one process.
    """
    if saved is not None and np.array_equal(np.asarray(saved), here):
        return
    process, processes, start, stop = (
        (0, 1, 0, padded) if saved is None else (int(v) for v in saved)
    )
    raise ValueError(
        f"it was saved by process {process} of {processes}, holding points "
        f"{start}-{stop - 1}, and this is process {here[0]} of {here[1]}, holding "
        f"points {here[2]}-{here[3] - 1}: resume with the same processes and "
        "devices per process"
    )


def history_arrays(history: History) -> dict[str, np.ndarray]:
    return {f"{HISTORY}{k}": v for k, v in history.arrays().items()}


def restore_history(data, padded: int, head_names) -> History:
    """The inverse of :func:`history_arrays`; ``head_names``: the fields of the
    agent's refit metrics."""
    arrays = {
        k.removeprefix(HISTORY): v for k, v in data.items() if k.startswith(HISTORY)
    }
    return History.from_arrays(padded, arrays, head_names)


def restore_state(template, data, sharding, padded: int):
    """The global device state shaped like ``template`` from this process's rows;
    ``ValueError`` if another layout of processes saved them."""
    if jax.process_count() > 1 or "layout" in data:
        here = layout_row(sharding, padded)
        check_layout(data.get("layout"), here, padded)
    # One path for any layout: with one process, this process's rows are all rows.
    rows = distributed.local_rows(sharding, padded)
    local = restore_tree(template, data, "state", rows.stop - rows.start, False)

    def to_global(leaf, value):
        array = distributed.from_local(value, sharding, (padded, *value.shape[1:]))
        if is_key(leaf):
            return jax.random.wrap_key_data(array)
        return array

    return jax.tree.map(to_global, template, local)


def restore_tree(template, data, prefix: str, rows: int | None = None, wrap=True):
    """Rebuild a pytree shaped like ``template`` (from ``eval_shape``) from named
    arrays; ``ValueError`` naming the first missing or mismatched entry.

    ``rows``: the entries hold only that many rows of the leading axis (one process's
    points). ``wrap=False`` leaves PRNG keys as their raw key data.
    """
    leaves = []
    for name, leaf in named_leaves(template, prefix).items():
        if name not in data:
            raise ValueError(f"it has no entry {name}")
        value = np.asarray(data[name])
        want = jax.eval_shape(jax.random.key_data, leaf) if is_key(leaf) else leaf
        shape = tuple(want.shape) if rows is None else (rows, *want.shape[1:])
        if value.shape != shape or value.dtype != want.dtype:
            raise ValueError(
                f"its entry {name} is {value.dtype}{list(value.shape)}, expected "
                f"{want.dtype}{list(shape)}"
            )
        if is_key(leaf) and wrap:
            value = jax.random.wrap_key_data(value)
        leaves.append(value)
    return jax.tree.unflatten(jax.tree.structure(template), leaves)


def agent_states(setup: Setup, data, num_points: int):
    """The trained agents ``[P, ...]`` in a snapshot's arrays (with or without the
    buffer), as ``setup.agent``'s methods take them.

    A run whose points did not divide evenly over its devices saved its padding
    points too, after its own (3 points on 2 devices: 4 rows); those are dropped.
    """

    def init(key, hp):
        state = setup.agent.init(key, setup.env.obs_dim, hp)
        return setup.agent.init_draw(state, key)[0]

    defaults = default_hparams(setup.static.agent)
    hp = jax.tree.map(lambda v: jnp.full((num_points,), v, jnp.float32), defaults)
    keys = jax.random.split(jax.random.key(0), num_points)
    template = jax.eval_shape(jax.vmap(init), keys, hp)
    first = next(iter(named_leaves(template, "state/agent")))
    saved = np.shape(data[first])[0] if first in data else num_points
    states = restore_tree(template, data, "state/agent", max(saved, num_points))
    return jax.tree.map(lambda x: x[:num_points], states)
