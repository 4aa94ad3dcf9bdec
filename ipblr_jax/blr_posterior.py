"""What a BLR posterior is used for: Thompson draws, the PAC-Bayes diagnostics, and its
covariance on demand.

Pure functions of a :class:`ipblr_jax.blr.BLRPosterior` (jax and chex only), in the
same two layouts as :mod:`ipblr_jax.blr`: one regression, or one agent's per-action
set ``[A, ...]``. The prior is an :class:`ipblr_jax.priors.IsotropicPrior` (then the
posterior's ``eigvecs`` must be orthonormal, as :func:`ipblr_jax.blr.blr_update` gives
them for that prior) or an :class:`ipblr_jax.priors.FullCovariancePrior` (any factor:
the general Gaussian formulas).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ipblr_jax._spectrum import HIGHEST
from ipblr_jax.blr import BLRPosterior, _check_layout, _check_posterior
from ipblr_jax.linalg import cholesky
from ipblr_jax.priors import (
    FullCovariancePrior,
    IsotropicPrior,
    check_prior,
    check_scalar,
)


def thompson_sample(key: jax.Array, posterior: BLRPosterior) -> jax.Array:
    """A draw ``w ~ N(m', S')``: ``w = m' + V (stddev * z)``, ``z ~ N(0, I)``, O(D^2).

    Args:
        key: a PRNG key.
        posterior: a :class:`BLRPosterior` with ``mean [..., D]``.

    Returns:
        ``[..., D]`` the sample, in the dtype of ``posterior.mean``.
    """
    _check_posterior(posterior)
    noise = jax.random.normal(key, posterior.mean.shape, posterior.stddev.dtype)
    scaled = (posterior.stddev * noise).astype(posterior.eigvecs.dtype)
    offset = jnp.einsum(
        "...ij,...j->...i", posterior.eigvecs, scaled, precision=HIGHEST
    )
    return posterior.mean + offset.astype(posterior.mean.dtype)


def posterior_covariance(posterior: BLRPosterior) -> jax.Array:
    """The posterior covariance ``S' = V diag(stddev^2) V^T``, formed on demand.

    ``S' = (I / sigma^2 + beta Phi^T Phi)^-1`` of paper eq (7), from the eigenbasis the
    posterior keeps: one ``D^3`` product per regression, which the refit itself no
    longer pays.

    Args:
        posterior: ``mean [..., D]``, ``eigvecs [..., D, D]``, ``stddev [..., D]``.

    Returns:
        ``[..., D, D]`` the covariance, in the dtype of ``posterior.eigvecs``.
    """
    _check_posterior(posterior)
    eigvecs = jnp.asarray(posterior.eigvecs)
    var = jnp.asarray(posterior.stddev, eigvecs.dtype) ** 2
    return jnp.einsum(
        "...ij,...j,...kj->...ik", eigvecs, var, eigvecs, precision=HIGHEST
    )


def _factor(prior: FullCovariancePrior, dtype) -> jax.Array:
    """The Cholesky factor ``L [..., D, D]`` of the prior's covariance."""
    cov = jnp.asarray(prior.cov, dtype)
    if cov.ndim == 2:
        return cholesky(cov)
    return jax.vmap(cholesky)(cov.reshape((-1,) + cov.shape[-2:])).reshape(cov.shape)


def _kl_full(posterior: BLRPosterior, prior: FullCovariancePrior) -> jax.Array:
    """The general Gaussian ``KL(N(m', S') || N(m_p, S0))``, ``S' = F diag(s^2) F^T``:
    ``1/2 [Tr(S0^-1 S') + d^T S0^-1 d - D + log|S0| - log|S'|]``, ``d = m' - m_p``."""
    dtype = posterior.mean.dtype
    factor = _factor(prior, dtype)  # L, S0 = L L^T
    scaled = posterior.eigvecs * posterior.stddev[..., None, :]  # F diag(s)
    solve = jax.scipy.linalg.solve_triangular
    whitened = solve(factor, scaled, lower=True)  # L^-1 F diag(s)
    diff = (posterior.mean - jnp.asarray(prior.mean, dtype))[..., None]
    shift = solve(factor, diff, lower=True)[..., 0]  # L^-1 d
    dim = posterior.mean.shape[-1]
    log_det_prior = 2 * jnp.sum(jnp.log(jnp.diagonal(factor, 0, -2, -1)), -1)
    log_det_post = 2 * jnp.linalg.slogdet(posterior.eigvecs)[1] + 2 * jnp.sum(
        jnp.log(posterior.stddev), -1
    )
    trace = jnp.sum(whitened**2, axis=(-2, -1))
    quad = jnp.sum(shift**2, -1)
    return 0.5 * (trace + quad - dim + log_det_prior - log_det_post)


def kl_posterior_prior(
    posterior: BLRPosterior, prior: IsotropicPrior | FullCovariancePrior
) -> jax.Array:
    """``KL(N(m', S') || N(m_p, sigma^2 I))``, the PAC-Bayes complexity term.

    The term of paper eq 2 is
    ``1/2 sum_i [r_i - 1 - log r_i] + ||m' - m_p||^2 / (2 sigma^2)`` with ``r_i`` the
    eigenvalues of ``S' / sigma^2`` (``r_i = 1 / (1 + x_i)`` for the posterior of eq 7).
    With ``FullCovariancePrior(m_p, S0)``: the general formula, ``1/2 [Tr(S0^-1 S') +
    (m' - m_p)^T S0^-1 (m' - m_p) - D + log|S0| - log|S'|]``.

    Args:
        posterior: ``mean [..., D]``.
        prior: ``IsotropicPrior(mean=m_p, scale=sigma)``, ``mean [..., D]`` and a
            scalar ``sigma > 0``; or ``FullCovariancePrior(mean=m_p, cov=S0)``,
            ``cov [..., D, D]``.

    Returns:
        ``[...]`` one KL per regression (``[A]`` in the per-action layout).
    """
    prior = check_prior(prior, _check_posterior(posterior), " like posterior.mean")
    if isinstance(prior, FullCovariancePrior):
        return _kl_full(posterior, prior)
    var = jnp.asarray(prior.scale, posterior.mean.dtype) ** 2
    ratio = posterior.stddev**2 / var
    mean_term = jnp.sum((posterior.mean - prior.mean) ** 2, axis=-1) / var
    return 0.5 * (jnp.sum(ratio - 1 - jnp.log(ratio), axis=-1) + mean_term)


def kl_predictive(
    phi: ArrayLike,
    posterior: BLRPosterior,
    prior: IsotropicPrior | FullCovariancePrior,
    beta: ArrayLike,
) -> jax.Array:
    """``KL(P_q || J_q)`` per state-action: posterior vs prior predictive (paper eq 8).

    ``v_P = 1/beta + phi^T S' phi``, ``v_J = 1/beta + sigma^2 |phi|^2`` (with
    ``FullCovariancePrior(m_p, S0)``: ``1/beta + phi^T S0 phi``),
    ``KL = 1/2 [log(v_J / v_P) + (v_P + ((m' - m_p)^T phi)^2) / v_J - 1]``.

    Args:
        phi: ``[N, D]`` (or ``[A, N, D]`` with a per-action posterior) features.
        posterior: the posterior, ``mean [D]`` (or ``[A, D]``).
        prior: ``IsotropicPrior(mean=m_p, scale=sigma)``, ``mean [D]`` (or ``[A, D]``)
            and a scalar ``sigma > 0``; or ``FullCovariancePrior(mean=m_p, cov=S0)``,
            ``cov [D, D]`` (or ``[A, D, D]``).
        beta: scalar noise precision.

    Returns:
        ``[N]`` (or ``[A, N]``) one KL per row.
    """
    phi = jnp.asarray(phi)
    _check_layout(phi, None, prior, None)
    check_scalar("beta", beta)
    if jnp.shape(posterior.mean) != jnp.shape(prior.mean):
        raise ValueError(
            f"posterior.mean must have shape {jnp.shape(prior.mean)}, "
            f"got {jnp.shape(posterior.mean)}"
        )
    _check_posterior(posterior)
    dtype = posterior.mean.dtype
    phi = phi.astype(dtype)
    noise_var = 1 / jnp.asarray(beta, dtype)
    coords = jnp.einsum("...nd,...de->...ne", phi, posterior.eigvecs, precision=HIGHEST)
    var_post = noise_var + jnp.sum(
        (coords * posterior.stddev[..., None, :]) ** 2, axis=-1
    )
    if isinstance(prior, FullCovariancePrior):
        prior_coords = jnp.einsum(
            "...nd,...de->...ne", phi, _factor(prior, dtype), precision=HIGHEST
        )
        var_prior = noise_var + jnp.sum(prior_coords**2, axis=-1)
    else:
        prior_var = jnp.asarray(prior.scale, dtype) ** 2
        var_prior = noise_var + prior_var * jnp.sum(phi**2, axis=-1)
    shift = jnp.einsum(
        "...nd,...d->...n", phi, posterior.mean - prior.mean, precision=HIGHEST
    )
    return 0.5 * (jnp.log(var_prior / var_post) + (var_post + shift**2) / var_prior - 1)
