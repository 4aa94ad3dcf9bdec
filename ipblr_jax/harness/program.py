"""The training program sharded over devices: every function of
:mod:`ipblr_jax.train` mapped over the point axis, each device running its own block of
points (of every process, under ``jax.distributed``:
:mod:`ipblr_jax.harness.distributed`).
"""

from __future__ import annotations

import functools
from typing import Any, NamedTuple

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ipblr_jax.config import StaticConfig
from ipblr_jax.train import Setup, chunk, evaluate, init_state, warmup


class Program(NamedTuple):
    """The jitted, vmapped functions of one static config (all over the point axis)."""

    init: Any
    warmup: Any
    chunk: Any
    evaluate: Any
    setup: Setup


def _point_mesh() -> Mesh:
    # All devices of all processes (jax.distributed), ordered by process: each
    # process holds one contiguous block of points. With one process: its devices.
    return Mesh(np.asarray(jax.devices()), ("points",))


def _per_device(fn, num_args: int):
    """``shard_map(vmap(fn))``: each device runs its own block of points.

    The points never talk to each other, so ``shard_map`` states what automatic
    partitioning might miss: no collective, no resharding of the buffer, ever.
    """
    specs = (PartitionSpec("points"),) * num_args
    return jax.shard_map(
        jax.vmap(fn),
        mesh=_point_mesh(),
        in_specs=specs,
        out_specs=PartitionSpec("points"),
        check_vma=False,  # no collectives: nothing to check
    )


def build_program(static: StaticConfig, chunk_blocks: int) -> Program:
    """The program of one static config: every function maps over the point axis,
    sharded over every device (of every process). Nothing compiles here; ``Run``
    compiles each function once per shape and keeps it in its cache."""
    setup = Setup.make(static)
    bind = functools.partial
    return Program(
        init=jax.jit(_per_device(bind(init_state, setup), 2)),
        warmup=jax.jit(_per_device(bind(warmup, setup), 2), donate_argnums=1),
        chunk=jax.jit(
            _per_device(bind(chunk, setup, chunk_blocks), 2), donate_argnums=1
        ),
        evaluate=jax.jit(_per_device(bind(evaluate, setup), 3)),
        setup=setup,
    )


def point_sharding(num_points: int) -> tuple[NamedSharding, int]:
    """The sharding of the point axis over all devices, and the padded size."""
    mesh = _point_mesh()
    padded = -(-num_points // mesh.size) * mesh.size
    return NamedSharding(mesh, PartitionSpec("points")), padded
