"""``eigh`` and ``cholesky`` that survive several CPU host devices (jax only).

With several host devices (``--xla_force_host_platform_device_count``) a batched CPU
``eigh`` (D >= 128) spreads its batch over the same thread pool that runs the devices;
once every thread runs a device, the call waits forever (seen with jaxlib 0.10.2 on 2
cores: 0% CPU, no progress). One matrix per call does not deadlock, so under ``vmap``
on such a topology the batch runs through ``lax.map``. Everywhere else (one CPU device,
GPUs) it is the ordinary batched ``jnp.linalg.eigh``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax


def serial_lapack() -> bool:
    """True where batched LAPACK calls must run one matrix at a time."""
    return jax.default_backend() == "cpu" and jax.local_device_count() > 1


@jax.custom_batching.custom_vmap
def eigh(gram: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The eigendecomposition of a symmetric ``gram [..., D, D]``.

    Returns:
        ``(eigvals [..., D], eigvecs [..., D, D])``.
    """
    eigvals, eigvecs = jnp.linalg.eigh(gram)
    return eigvals, eigvecs


@eigh.def_vmap
def _eigh_batched(axis_size, in_batched, gram):
    del axis_size, in_batched
    if serial_lapack():
        return lax.map(eigh, gram), (True, True)
    eigvals, eigvecs = jnp.linalg.eigh(gram)
    return (eigvals, eigvecs), (True, True)


@jax.custom_batching.custom_vmap
def cholesky(matrix: jax.Array) -> jax.Array:
    """The lower Cholesky factor ``L [..., D, D]`` of a symmetric positive definite
    ``matrix [..., D, D]`` (``matrix = L L^T``), batched as :func:`eigh` is."""
    return jnp.linalg.cholesky(matrix)


@cholesky.def_vmap
def _cholesky_batched(axis_size, in_batched, matrix):
    del axis_size, in_batched
    if serial_lapack():
        return lax.map(cholesky, matrix), True
    return jnp.linalg.cholesky(matrix), True
