"""Bayesian linear regression with an informative prior (IP-BLR), as pure functions.

The model (paper eq 3, 5): ``y = w^T phi + eps``, ``eps ~ N(0, 1/beta)``, with the prior
``w ~ N(m_p, sigma^2 I)`` (Definition 1), passed as one object,
``IsotropicPrior(mean=m_p, scale=sigma)``, or with a full covariance ``N(m_p, S0)`` as
``FullCovariancePrior(mean=m_p, cov=S0)`` (:mod:`ipblr_jax.priors`, which says how that
kind is reduced to the first). Every function here handles ONE regression, or
one agent's per-action set of regressions that share a single noise precision ``beta``.
Seeds and hyperparameter points are added by the caller with ``jax.vmap``.

Dimension letters: ``N`` rows passed in, ``M`` rows that count (the mask's ones), ``D``
feature dim, ``A`` actions.

Layouts accepted by every data function:

* single: ``phi [N, D]``, ``y [N]``, ``prior.mean [D]``, ``mask [N]``;
* per-action, one shared beta: ``phi [A, N, D]``, ``y [A, N]``, ``prior.mean [A, D]``,
  ``mask [A, N]``. These are ``A`` independent regressions (``phi(s, a) = onehot(a) kron
  phi(s)`` makes the Gram matrix block diagonal) whose beta update pools their sums.

Numerics (:mod:`ipblr_jax._spectrum`). Each call forms one Gram matrix
``G = Phi^T Phi`` and one eigendecomposition ``G = V diag(lam) V^T`` per regression;
every beta iteration is then O(D) for the mean and the trace and O(N D) for the
residual. Eigenvalues at or below ``4 * eps(dtype) * max(lam)``
are treated as exactly zero, and so is the projection of the data on their
eigenvectors: the posterior never moves along a direction the data did not see.
``M - gamma`` is computed as ``(M - rank) + sum 1 / (1 + x)``. The computation runs in
the inputs' floating dtype, promoted to at least float32: float32 on device by default,
float64 when the caller enables x64 and passes float64 arrays. All products use
``Precision.HIGHEST`` so that GPUs do not drop to TF32. The posterior keeps its
eigenbasis, not its covariance: :func:`ipblr_jax.blr_posterior.posterior_covariance`
forms ``S'`` (one more D^3 product per regression) where a caller needs it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax
from jax.typing import ArrayLike

from ipblr_jax._spectrum import HIGHEST, Spectrum, Stats, all_stats, spectra
from ipblr_jax.linalg import cholesky
from ipblr_jax.priors import (
    BETA_MAX,
    BETA_MIN,
    BetaPrior,
    FullCovariancePrior,
    IsotropicPrior,
    check_beta_prior,
    check_prior,
    check_scalar,
)

__all__ = [
    "BETA_MAX",
    "BETA_MIN",
    "RULES",
    "BLRPosterior",
    "BetaPrior",
    "FixedPointHistory",
    "FullCovariancePrior",
    "IsotropicPrior",
    "beta_fixed_point",
    "blr_update",
    "log_evidence",
    "rank_one_update",
]

RULES = ("paper", "mackay")


class BLRPosterior(NamedTuple):
    """The posterior ``N(m', S')`` of paper eq (7), kept in its eigenbasis.

    ``S' = (I / sigma^2 + beta G)^-1 = V diag(stddev^2) V^T`` is not stored: draws and
    the KLs need only ``V`` and ``stddev``, and
    :func:`ipblr_jax.blr_posterior.posterior_covariance` forms it on demand.

    Attributes:
        mean: ``[..., D]`` posterior mean ``m'``.
        eigvecs: ``[..., D, D]`` orthonormal eigenvectors ``V`` of ``S'`` (columns).
        stddev: ``[..., D]`` square roots of the eigenvalues of ``S'``,
            ``sigma / sqrt(1 + sigma^2 beta lam)``.
    """

    mean: jax.Array
    eigvecs: jax.Array
    stddev: jax.Array


class FixedPointHistory(NamedTuple):
    """Per-iteration record of Algorithm 2; entry ``k`` is taken at ``beta_k``.

    Attributes:
        beta: ``[num_iters + 1]``; ``beta[0]`` is the initial beta, ``beta[-1]`` the
            result.
        mse: ``[num_iters + 1]`` ``||y - Phi m'(beta_k)||^2 / M``, pooled over actions.
        trace: ``[num_iters + 1]`` ``T = Tr(Phi S'(beta_k) Phi^T)``, pooled over
            actions.
        log_evidence: ``[num_iters + 1]`` ``log p(y | beta_k)``, summed over actions.
        prior_mse: ``[]`` ``||y - Phi m_p||^2 / M``, the MSE of the prior mean itself.
    """

    beta: jax.Array
    mse: jax.Array
    trace: jax.Array
    log_evidence: jax.Array
    prior_mse: jax.Array


def _check_layout(phi, y, prior, mask) -> bool:
    """Validates shapes (``y=None``: no targets); True for the ``[A, N, D]`` layout."""
    phi_shape = jnp.shape(phi)
    if len(phi_shape) not in (2, 3):
        raise ValueError(f"phi must be [N, D] or [A, N, D], got shape {phi_shape}")
    context = f" for phi of shape {phi_shape}"
    check_prior(prior, phi_shape[:-2] + phi_shape[-1:], context)
    for name, value in (("y", y), ("mask", mask)):
        if value is not None and jnp.shape(value) != phi_shape[:-1]:
            raise ValueError(
                f"{name} must have shape {phi_shape[:-1]}{context}, "
                f"got {jnp.shape(value)}"
            )
    return len(phi_shape) == 3


def _check_posterior(posterior, rank: int | None = None) -> tuple[int, ...]:
    """Validates a :class:`BLRPosterior`'s fields against each other (``mean
    [..., D]``, ``eigvecs [..., D, D]``, ``stddev [..., D]``; ``rank``: the mean's
    rank, if only one is allowed); returns the mean's shape."""
    if not all(hasattr(posterior, name) for name in BLRPosterior._fields):
        raise ValueError(
            "posterior must be a BLRPosterior(mean, eigvecs, stddev), got "
            f"{type(posterior).__name__}"
        )
    mean_shape = jnp.shape(posterior.mean)
    if rank is not None and len(mean_shape) != rank:
        wanted = "[D]" if rank == 1 else f"of rank {rank}"
        raise ValueError(f"posterior.mean must be {wanted}, got shape {mean_shape}")
    if not mean_shape:
        raise ValueError(f"posterior.mean must be [..., D], got shape {mean_shape}")
    expected = {"eigvecs": mean_shape + mean_shape[-1:], "stddev": mean_shape}
    for name, shape in expected.items():
        if jnp.shape(getattr(posterior, name)) != shape:
            raise ValueError(
                f"posterior.{name} must have shape {shape} for posterior.mean of "
                f"shape {mean_shape}, got {jnp.shape(getattr(posterior, name))}"
            )
    return mean_shape


def _check_iteration(num_iters, rule) -> None:
    if not isinstance(num_iters, int) or num_iters < 0:
        raise ValueError(f"num_iters must be a non-negative int, got {num_iters!r}")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")


class _Back(NamedTuple):
    """A full-covariance prior's map back from ``u`` to ``w = m + L u``."""

    mean: jax.Array  # [A, D] m
    factor: jax.Array  # [A, D, D] L, S0 = L L^T


def _prepare(phi, y, prior, beta, mask):
    """Checks arguments; returns per-action arrays ``[A, N, D]`` in the compute dtype,
    ``(per_action, phi, y, prior_mean, keep, sigma, beta, back)``. A
    :class:`FullCovariancePrior` comes back reduced to the isotropic case (the
    regression of ``y - phi m`` on ``phi L`` with the prior ``N(0, I)``), with
    ``back`` its map back; None for an :class:`IsotropicPrior`."""
    per_action = _check_layout(phi, y, prior, mask)
    check_scalar("beta", beta)
    dtype = jnp.result_type(
        jnp.asarray(phi).dtype,
        jnp.asarray(y).dtype,
        jnp.asarray(prior.mean).dtype,
        jnp.float32,
    )
    phi = jnp.asarray(phi, dtype)
    y = jnp.asarray(y, dtype)
    prior_mean = jnp.asarray(prior.mean, dtype)
    keep = jnp.ones(y.shape, bool) if mask is None else jnp.asarray(mask) > 0
    if not per_action:
        phi, y, prior_mean, keep = phi[None], y[None], prior_mean[None], keep[None]
    beta = jnp.asarray(beta, dtype)
    if isinstance(prior, IsotropicPrior):
        sigma = jnp.asarray(prior.scale, dtype)
        return per_action, phi, y, prior_mean, keep, sigma, beta, None
    cov = jnp.asarray(prior.cov, dtype)
    factor = jax.vmap(cholesky)(cov if per_action else cov[None])  # [A, D, D]
    y = y - jnp.einsum("and,ad->an", phi, prior_mean, precision=HIGHEST)
    phi = jnp.einsum("and,ade->ane", phi, factor, precision=HIGHEST)
    back = _Back(prior_mean, factor)
    zeros = jnp.zeros_like(prior_mean)
    return per_action, phi, y, zeros, keep, jnp.ones((), dtype), beta, back


def _map_back(posterior: BLRPosterior, back: _Back | None) -> BLRPosterior:
    """The posterior over ``w = m + L u`` from the one over ``u``: ``m + L m'_u`` and
    the factor ``L V`` (identity without a full-covariance prior)."""
    if back is None:
        return posterior
    mean = back.mean + jnp.einsum(
        "ade,ae->ad", back.factor, posterior.mean, precision=HIGHEST
    )
    eigvecs = jnp.matmul(back.factor, posterior.eigvecs, precision=HIGHEST)
    return BLRPosterior(mean=mean, eigvecs=eigvecs, stddev=posterior.stddev)


class _BetaTerms(NamedTuple):
    """A :class:`BetaPrior` in the compute dtype: its pseudo-data and its interval."""

    rows: jax.Array
    sq: jax.Array
    low: jax.Array
    high: jax.Array

    @classmethod
    def make(cls, beta_prior: BetaPrior, dtype) -> _BetaTerms:
        rows, sq = beta_prior.pseudo_rows(dtype)
        low, high = (
            jnp.asarray(b, dtype) for b in (beta_prior.beta_min, beta_prior.beta_max)
        )
        return cls(rows=rows, sq=sq, low=low, high=high)


def _next_beta(stats: Stats, num_rows, beta, rule, terms: _BetaTerms):
    """One pooled beta update: eq (16) (``paper``) or MacKay's ``(M - gamma) / R``, each
    with the hyperprior's pseudo-rows (none when ``nu = 0``)."""
    sq_residual = jnp.sum(stats.sq_residual)
    if rule == "paper":
        # Tr(Sigma_y) with Sigma_y = I / beta + Phi S' Phi^T, the posterior predictive;
        # with the prior, a half-damped EM step in 1 / beta towards
        # (T + R + nu s0^2) / (M + nu - 2).
        rows = num_rows + terms.rows
        spread = rows / beta + jnp.sum(stats.trace) + sq_residual + terms.sq
        new = 2 * rows / spread
    else:
        dof_left = jnp.sum(stats.dof_left) + terms.rows
        sq = sq_residual + terms.sq
        new = jnp.where(sq > 0, dof_left / jnp.where(sq > 0, sq, 1), terms.high)
    new = jnp.where(num_rows > 0, new, beta)  # no data: nothing to learn
    return jnp.clip(new, terms.low, terms.high)


def _posterior(spec: Spectrum, stats: Stats) -> BLRPosterior:
    return BLRPosterior(mean=stats.mean, eigvecs=spec.eigvecs, stddev=stats.stddev)


def _squeeze(tree, per_action: bool):
    return tree if per_action else jax.tree.map(lambda a: a[0], tree)


def blr_update(
    phi: ArrayLike,
    y: ArrayLike,
    prior: IsotropicPrior | FullCovariancePrior,
    beta: ArrayLike,
    mask: ArrayLike | None = None,
) -> BLRPosterior:
    """The IP-BLR posterior, paper eq (7) with the prior ``N(m_p, sigma^2 I)``.

    ``S' = (I / sigma^2 + beta Phi^T Phi)^-1``,
    ``m' = S' (m_p / sigma^2 + beta Phi^T y)``; with ``FullCovariancePrior(m_p, S0)``,
    ``S' = (S0^-1 + beta Phi^T Phi)^-1`` and ``m' = S' (S0^-1 m_p + beta Phi^T y)``
    (its ``eigvecs`` are then the factor ``L V``, ``S0 = L L^T``, not orthonormal).

    Args:
        phi: ``[N, D]`` features, or ``[A, N, D]`` for A per-action regressions.
        y: ``[N]`` (or ``[A, N]``) regression targets.
        prior: ``IsotropicPrior(mean=m_p, scale=sigma)``, ``mean [D]`` (or ``[A, D]``)
            and a scalar ``sigma > 0``; or ``FullCovariancePrior(mean=m_p, cov=S0)``,
            ``cov [D, D]`` (or ``[A, D, D]``) symmetric positive definite.
        beta: scalar noise precision, ``> 0``.
        mask: optional ``[N]`` (or ``[A, N]``) row weights in {0, 1}; a zero row is
            exactly a dropped row.

    Returns:
        The posterior; its fields have a leading ``A`` axis in the per-action layout.
    """
    per_action, phi, y, prior_mean, keep, sigma, beta, back = _prepare(
        phi, y, prior, beta, mask
    )
    spec = spectra(phi, y, prior_mean, keep)
    posterior = _map_back(_posterior(spec, all_stats(spec, sigma, beta)), back)
    return _squeeze(posterior, per_action)


def log_evidence(
    phi: ArrayLike,
    y: ArrayLike,
    prior: IsotropicPrior | FullCovariancePrior,
    beta: ArrayLike,
    mask: ArrayLike | None = None,
) -> jax.Array:
    """``log p(y | beta)``, the marginal likelihood.

    ``p(y | beta) = N(y; Phi m_p, I / beta + sigma^2 Phi Phi^T)``: Bishop (2006) eq 3.86
    with the prior ``N(m_p, sigma^2 I)``; the corrected reading of paper eq (14). With
    ``FullCovariancePrior(m_p, S0)`` the covariance is ``I / beta + Phi S0 Phi^T``. In
    the per-action layout it is the sum over the A regressions.

    Args: as :func:`blr_update`.

    Returns:
        ``[]`` the log evidence.
    """
    _, phi, y, prior_mean, keep, sigma, beta, _ = _prepare(phi, y, prior, beta, mask)
    return jnp.sum(
        all_stats(spectra(phi, y, prior_mean, keep), sigma, beta).log_evidence
    )


def beta_fixed_point(
    phi: ArrayLike,
    y: ArrayLike,
    prior: IsotropicPrior | FullCovariancePrior,
    beta: ArrayLike,
    *,
    num_iters: int = 20,
    rule: str = "paper",
    mask: ArrayLike | None = None,
    beta_prior: BetaPrior | None = None,
) -> tuple[jax.Array, BLRPosterior, FixedPointHistory]:
    """Algorithm 2: alternate the posterior (eq 7) and the noise precision update.

    ``rule="paper"`` is eq (16), ``beta <- 2M / (Tr(Sigma_y) + ||y - Phi m'||^2)`` with
    ``Sigma_y = I / beta + Phi S' Phi^T`` (a half-damped EM step in ``1 / beta``; the
    evidence never decreases). ``rule="mackay"`` is ``beta <- (M - gamma) / R`` with
    ``gamma = sum x / (1 + x)`` (Bishop eq 3.95). Both have the evidence's stationary
    point ``beta (T + R) = M`` as their fixed point. In the per-action layout one beta
    is shared, built from sums pooled over the actions. beta is clipped to
    ``[beta_prior.beta_min, beta_prior.beta_max]`` (default ``[BETA_MIN, BETA_MAX]``)
    before the first update and after every one.

    With ``beta_prior.nu > 0`` a hyperprior ``beta ~ Gamma(nu / 2, rate nu s0^2 / 2)``
    (:class:`BetaPrior`: ``nu`` pseudo-rows of noise variance ``s0^2``) turns both into
    updates towards the maximum of evidence + log prior, ``beta (T + R + nu s0^2) =
    M + nu - 2``, which stays below ``(M + nu - 2) / (nu s0^2)`` however well the data
    fit (the paper's rule stays an EM step, so evidence + log prior never decreases).

    Args:
        phi, y, prior, mask: as :func:`blr_update`.
        beta: scalar initial noise precision, ``> 0`` (warm start from the last update).
        num_iters: static number of beta updates, ``>= 0``.
        rule: ``"paper"`` or ``"mackay"``.
        beta_prior: a :class:`BetaPrior` (scalar fields, traced or not); None: no
            hyperprior, beta in ``[BETA_MIN, BETA_MAX]``.

    Returns:
        ``(beta, posterior, history)``: the final ``[]`` beta, the posterior AT that
        beta, and the :class:`FixedPointHistory` with ``[num_iters + 1]`` arrays.
    """
    _check_iteration(num_iters, rule)
    per_action, phi, y, prior_mean, keep, sigma, beta, back = _prepare(
        phi, y, prior, beta, mask
    )
    terms = _BetaTerms.make(check_beta_prior(beta_prior), beta.dtype)
    beta = jnp.clip(beta, terms.low, terms.high)
    spec = spectra(phi, y, prior_mean, keep)
    num_rows = jnp.sum(spec.num_rows)
    safe_rows = jnp.maximum(num_rows, 1)

    def record(history, k, beta, stats):
        return FixedPointHistory(
            beta=history.beta.at[k].set(beta),
            mse=history.mse.at[k].set(jnp.sum(stats.sq_residual) / safe_rows),
            trace=history.trace.at[k].set(jnp.sum(stats.trace)),
            log_evidence=history.log_evidence.at[k].set(jnp.sum(stats.log_evidence)),
            prior_mse=history.prior_mse,
        )

    def body(k, carry):
        beta, history = carry
        stats = all_stats(spec, sigma, beta)
        history = record(history, k, beta, stats)
        return _next_beta(stats, num_rows, beta, rule, terms), history

    empty = jnp.zeros(num_iters + 1, beta.dtype)
    history = FixedPointHistory(
        empty, empty, empty, empty, jnp.sum(spec.prior_sq_residual) / safe_rows
    )
    beta, history = lax.fori_loop(0, num_iters, body, (beta, history))
    stats = all_stats(spec, sigma, beta)
    history = record(history, num_iters, beta, stats)
    posterior = _map_back(_posterior(spec, stats), back)
    return beta, _squeeze(posterior, per_action), history


def rank_one_update(
    posterior: BLRPosterior,
    phi: ArrayLike,
    y: ArrayLike,
    beta: ArrayLike,
    prior_mean: ArrayLike | None = None,
) -> BLRPosterior:
    """One more row ``(phi, y)``, with ``posterior`` ``N(m, S)`` as the prior: exact
    sequential Bayes in O(D^2), the same posterior as :func:`blr_update` with
    ``FullCovariancePrior(m, S)`` on that row.

    With ``s = 1 / beta + phi^T S phi``: ``S' = S - S phi phi^T S / s`` and
    ``m' = m_p + S phi (y - phi^T m_p) / s``, ``m_p`` the prior's mean (``m``, or
    ``prior_mean``). ``S'`` is kept as a factor (Potter's square-root update): with
    ``S = F F^T`` (``F = V diag(stddev)``) and ``u = F^T phi``,
    ``F' = F - a (F u) u^T``, ``a = 1 / (s + sqrt(s / beta))``, so that
    ``F' F'^T = S'`` exactly; the result has ``eigvecs = F'`` (not orthonormal) and
    ``stddev = 1``, which :func:`ipblr_jax.blr_posterior.thompson_sample` and
    ``posterior_covariance`` take as they are.

    Args:
        posterior: the prior ``N(m, S)``: ``mean [D]``, ``eigvecs [D, D]``,
            ``stddev [D]`` (one regression).
        phi: ``[D]`` the row's features.
        y: ``[]`` its target.
        beta: ``[]`` noise precision, ``> 0``.
        prior_mean: ``[D]`` the prior's mean if not ``m`` (e.g. zeros: a prior that
            keeps the covariance and forgets the mean); None: ``m``.

    Returns:
        The posterior ``N(m', S')``, in ``posterior.mean``'s dtype.
    """
    mean_shape = _check_posterior(posterior, rank=1)
    context = f" for posterior.mean of shape {mean_shape}"
    for name, value in (("phi", phi), ("prior_mean", prior_mean)):
        if value is not None and jnp.shape(value) != mean_shape:
            raise ValueError(
                f"{name} must have shape {mean_shape}{context}, got {jnp.shape(value)}"
            )
    if jnp.shape(y) != ():
        raise ValueError(f"y must be a scalar (one row), got shape {jnp.shape(y)}")
    check_scalar("beta", beta)
    mean = jnp.asarray(posterior.mean)
    dtype = mean.dtype
    phi = jnp.asarray(phi, dtype)
    prior_mean = mean if prior_mean is None else jnp.asarray(prior_mean, dtype)
    noise_var = 1 / jnp.asarray(beta, dtype)
    factor = jnp.asarray(posterior.eigvecs, dtype) * posterior.stddev.astype(dtype)
    u = jnp.matmul(phi, factor, precision=HIGHEST)  # F^T phi
    scale = noise_var + jnp.sum(u**2)
    gain = jnp.matmul(factor, u, precision=HIGHEST)  # S phi
    residual = jnp.asarray(y, dtype) - jnp.dot(phi, prior_mean, precision=HIGHEST)
    a = 1 / (scale + jnp.sqrt(scale * noise_var))
    return BLRPosterior(
        mean=prior_mean + gain * residual / scale,
        eigvecs=factor - a * jnp.outer(gain, u),
        stddev=jnp.ones_like(mean),
    )
