"""One regression's spectrum and its posterior quantities at a beta (private to blr).

Each regression forms one Gram matrix ``G = Phi^T Phi`` and one eigendecomposition
``G = V diag(lam) V^T``; every beta is then O(D) for the mean and the trace and O(N D)
for the residual. Dimension letters as in :mod:`ipblr_jax.blr`.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
from jax import lax

from ipblr_jax.linalg import eigh

HIGHEST = lax.Precision.HIGHEST
# eigh's absolute error is a few eps * max(lam), whatever D is: the computed eigenvalues
# of exact null directions stay below 3.1 eps * max(lam) for D = 16 to 1024 (float32).
# The former threshold, D * eps * max(lam), also dropped directions the data did see:
# 140-150 of 256 for CartPole-like features (random 4-50-256 MLP, cond(G) ~ 3e6), which
# put beta up to 45% and the training MSE up to 2x off the exact (float64) posterior.
# At 4 * eps * max(lam) both are within about 2% there (tests/test_blr.py).
NULL_EIGVAL_FACTOR = 4


class Spectrum(NamedTuple):
    """One regression after its single Gram matrix and eigendecomposition."""

    phi: jax.Array  # [N, D], masked rows zeroed
    y: jax.Array  # [N], masked rows zeroed
    prior_mean: jax.Array  # [D]
    eigvals: jax.Array  # [D], clipped at 0, unseen directions exactly 0
    eigvecs: jax.Array  # [D, D]
    proj: jax.Array  # [D], V^T Phi^T (y - Phi m_p), 0 on unseen directions
    seen: jax.Array  # [D] bool
    num_rows: jax.Array  # [] M, rows kept by the mask
    rank: jax.Array  # [] number of seen directions
    prior_sq_residual: jax.Array  # [] ||y - Phi m_p||^2


class Stats(NamedTuple):
    """One regression's posterior quantities at one beta."""

    mean: jax.Array  # [D]
    stddev: jax.Array  # [D]
    sq_residual: jax.Array  # [] R
    trace: jax.Array  # [] T
    dof_left: jax.Array  # [] M - gamma
    log_evidence: jax.Array  # []


def spectrum(phi: jax.Array, y: jax.Array, prior_mean: jax.Array, keep: jax.Array):
    """The one Gram matrix and eigendecomposition of a regression, ``phi [N, D]``."""
    chex.assert_rank([phi, y, prior_mean, keep], [2, 1, 1, 1])
    # where(), not a product: a dropped row with inf/NaN features must not leak in.
    phi = jnp.where(keep[:, None], phi, 0)
    y = jnp.where(keep, y, 0)
    gram = jnp.matmul(phi.T, phi, precision=HIGHEST)
    eigvals, eigvecs = eigh(gram)
    tol = NULL_EIGVAL_FACTOR * jnp.finfo(phi.dtype).eps * jnp.max(eigvals)
    seen = eigvals > tol
    eigvals = jnp.where(seen, eigvals, 0)
    prior_residual = y - jnp.matmul(phi, prior_mean, precision=HIGHEST)
    # V^T Phi^T (y - Phi m_p) rather than V^T (b - G m_p): no cancellation when m_p
    # fits.
    proj = jnp.matmul(
        eigvecs.T,
        jnp.matmul(phi.T, prior_residual, precision=HIGHEST),
        precision=HIGHEST,
    )
    return Spectrum(
        phi=phi,
        y=y,
        prior_mean=prior_mean,
        eigvals=eigvals,
        eigvecs=eigvecs,
        proj=jnp.where(seen, proj, 0),
        seen=seen,
        num_rows=jnp.sum(keep).astype(phi.dtype),
        rank=jnp.sum(seen).astype(phi.dtype),
        prior_sq_residual=jnp.sum(prior_residual**2),
    )


def stats(spec: Spectrum, sigma: jax.Array, beta: jax.Array) -> Stats:
    """Posterior (eq 7) and evidence terms of one regression at one beta, O(N D)."""
    var = sigma**2
    x = var * beta * spec.eigvals
    step = var * beta / (1 + x) * spec.proj  # V^T (m' - m_p)
    mean = spec.prior_mean + jnp.matmul(spec.eigvecs, step, precision=HIGHEST)
    residual = spec.y - jnp.matmul(spec.phi, mean, precision=HIGHEST)
    sq_residual = jnp.sum(residual**2)
    log_det = jnp.sum(jnp.log1p(x))  # log |I + sigma^2 beta G|
    # Bishop (2006) eq 3.86 with the prior N(m_p, sigma^2 I).
    log_evidence = 0.5 * (
        spec.num_rows * (jnp.log(beta) - math.log(2 * math.pi))
        - log_det
        - beta * sq_residual
        - jnp.sum(step**2) / var
    )
    return Stats(
        mean=mean,
        stddev=sigma / jnp.sqrt(1 + x),
        sq_residual=sq_residual,
        trace=jnp.sum(var * spec.eigvals / (1 + x)),
        dof_left=(spec.num_rows - spec.rank)
        + jnp.sum(jnp.where(spec.seen, 1 / (1 + x), 0)),
        log_evidence=log_evidence,
    )


spectra = jax.vmap(spectrum)
all_stats = jax.vmap(stats, in_axes=(0, None, None))
