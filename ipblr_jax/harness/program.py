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


def point_devices(num_points: int) -> list[jax.Device]:
    """The devices that the point axis of ``num_points`` points is sharded over.

    With one process: the fewest of its devices that give every device as few points
    as all of them would, ``ceil(P / ceil(P / devices))``; so no device trains a
    padding point unless the points do not divide evenly (5 points on 16 devices: 5
    devices, one point each, where padding to all 16 would train 11 points for
    nothing; 20 points on 16: 10 devices, two each, not 32 points). The wall time is
    that of all devices (the same points per device), and on CPU the host devices that
    are left out leave their cores to the others. With several processes
    (jax.distributed): every device of every process, ordered by process, so that
    each process holds one contiguous block of points.
    """
    devices = jax.devices()
    if jax.process_count() > 1:
        return devices
    per_device = -(-num_points // len(devices))
    return devices[: -(-num_points // per_device)]


def point_mesh(num_points: int) -> Mesh:
    """The 1-D mesh ``("points",)`` over :func:`point_devices`."""
    return Mesh(np.asarray(point_devices(num_points)), ("points",))


def _per_device(fn, num_args: int, mesh: Mesh):
    """``shard_map(vmap(fn))``: each device runs its own block of points.

    The points never talk to each other, so ``shard_map`` states what automatic
    partitioning might miss: no collective, no resharding of the buffer, ever.
    """
    specs = (PartitionSpec("points"),) * num_args
    return jax.shard_map(
        jax.vmap(fn),
        mesh=mesh,
        in_specs=specs,
        out_specs=PartitionSpec("points"),
        check_vma=False,  # no collectives: nothing to check
    )


def build_program(
    static: StaticConfig, chunk_blocks: int, mesh: Mesh, block_steps: int | None = None
) -> Program:
    """The program of one static config: every function maps over the point axis,
    sharded over the devices of ``mesh`` (:func:`point_mesh`), with blocks of
    ``block_steps`` env steps (None: the agent's). Nothing compiles here; ``Run``
    compiles each function once per shape and keeps it in its cache."""
    setup = Setup.make(static, block_steps)
    bind = functools.partial
    return Program(
        init=jax.jit(_per_device(bind(init_state, setup), 2, mesh)),
        warmup=jax.jit(_per_device(bind(warmup, setup), 2, mesh), donate_argnums=1),
        chunk=jax.jit(
            _per_device(bind(chunk, setup, chunk_blocks), 2, mesh), donate_argnums=1
        ),
        evaluate=jax.jit(_per_device(bind(evaluate, setup), 3, mesh)),
        setup=setup,
    )


def point_sharding(num_points: int) -> tuple[NamedSharding, int]:
    """The sharding of the point axis over :func:`point_devices`, and the padded size
    (a multiple of their number)."""
    mesh = point_mesh(num_points)
    padded = -(-num_points // mesh.size) * mesh.size
    return NamedSharding(mesh, PartitionSpec("points")), padded
