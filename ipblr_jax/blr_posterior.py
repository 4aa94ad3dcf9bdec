"""What a BLR posterior is used for: Thompson draws and the PAC-Bayes diagnostics.

Pure functions of a :class:`ipblr_jax.blr.BLRPosterior` (jax and chex only), in the
same two layouts as :mod:`ipblr_jax.blr`: one regression, or one agent's per-action
set ``[A, ...]``.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from jax.typing import ArrayLike

from ipblr_jax._spectrum import HIGHEST
from ipblr_jax.blr import BLRPosterior, _check_layout, _check_scalar


def thompson_sample(key: jax.Array, posterior: BLRPosterior) -> jax.Array:
    """A draw ``w ~ N(m', S')``: ``w = m' + V (stddev * z)``, ``z ~ N(0, I)``, O(D^2).

    Args:
        key: a PRNG key.
        posterior: a :class:`BLRPosterior` with ``mean [..., D]``.

    Returns:
        ``[..., D]`` the sample, in the dtype of ``posterior.mean``.
    """
    chex.assert_equal_shape([posterior.mean, posterior.stddev])
    chex.assert_rank(posterior.eigvecs, posterior.mean.ndim + 1)
    noise = jax.random.normal(key, posterior.mean.shape, posterior.stddev.dtype)
    scaled = (posterior.stddev * noise).astype(posterior.eigvecs.dtype)
    offset = jnp.einsum(
        "...ij,...j->...i", posterior.eigvecs, scaled, precision=HIGHEST
    )
    return posterior.mean + offset.astype(posterior.mean.dtype)


def kl_posterior_prior(
    posterior: BLRPosterior, prior_mean: ArrayLike, sigma: ArrayLike
) -> jax.Array:
    """``KL(N(m', S') || N(m_p, sigma^2 I))``, the PAC-Bayes complexity term (paper eq 2).

    ``1/2 sum_i [r_i - 1 - log r_i] + ||m' - m_p||^2 / (2 sigma^2)`` with ``r_i`` the
    eigenvalues of ``S' / sigma^2`` (``r_i = 1 / (1 + x_i)`` for the posterior of eq 7).

    Args:
        posterior: ``mean [..., D]``.
        prior_mean: ``[..., D]``.
        sigma: scalar prior standard deviation.

    Returns:
        ``[...]`` one KL per regression (``[A]`` in the per-action layout).
    """
    _check_scalar("sigma", sigma)
    if jnp.shape(prior_mean) != posterior.mean.shape:
        raise ValueError(
            f"prior_mean must have shape {posterior.mean.shape}, got {jnp.shape(prior_mean)}"
        )
    var = jnp.asarray(sigma, posterior.mean.dtype) ** 2
    ratio = posterior.stddev**2 / var
    mean_term = jnp.sum((posterior.mean - prior_mean) ** 2, axis=-1) / var
    return 0.5 * (jnp.sum(ratio - 1 - jnp.log(ratio), axis=-1) + mean_term)


def kl_predictive(
    phi: ArrayLike,
    posterior: BLRPosterior,
    prior_mean: ArrayLike,
    sigma: ArrayLike,
    beta: ArrayLike,
) -> jax.Array:
    """``KL(P_q || J_q)`` per state-action: posterior vs prior predictive (paper eq 8).

    ``v_P = 1/beta + phi^T S' phi``, ``v_J = 1/beta + sigma^2 |phi|^2``,
    ``KL = 1/2 [log(v_J / v_P) + (v_P + ((m' - m_p)^T phi)^2) / v_J - 1]``.

    Args:
        phi: ``[N, D]`` (or ``[A, N, D]`` with a per-action posterior) features.
        posterior: the posterior, ``mean [D]`` (or ``[A, D]``).
        prior_mean: ``[D]`` (or ``[A, D]``).
        sigma: scalar prior standard deviation.
        beta: scalar noise precision.

    Returns:
        ``[N]`` (or ``[A, N]``) one KL per row.
    """
    phi = jnp.asarray(phi)
    _check_layout(phi, phi[..., 0], prior_mean, None)
    _check_scalar("sigma", sigma)
    _check_scalar("beta", beta)
    if posterior.mean.shape != jnp.shape(prior_mean):
        raise ValueError(
            f"posterior.mean must have shape {jnp.shape(prior_mean)}, "
            f"got {posterior.mean.shape}"
        )
    dtype = posterior.mean.dtype
    phi = phi.astype(dtype)
    noise_var = 1 / jnp.asarray(beta, dtype)
    coords = jnp.einsum("...nd,...de->...ne", phi, posterior.eigvecs, precision=HIGHEST)
    var_post = noise_var + jnp.sum(
        (coords * posterior.stddev[..., None, :]) ** 2, axis=-1
    )
    var_prior = noise_var + jnp.asarray(sigma, dtype) ** 2 * jnp.sum(phi**2, axis=-1)
    shift = jnp.einsum(
        "...nd,...d->...n", phi, posterior.mean - prior_mean, precision=HIGHEST
    )
    return 0.5 * (jnp.log(var_prior / var_post) + (var_post + shift**2) / var_prior - 1)
