"""Bayesian linear regression with an informative prior (IP-BLR), as pure functions.

The model (paper eq 3, 5): ``y = w^T phi + eps``, ``eps ~ N(0, 1/beta)``, with the prior
``w ~ N(m_p, sigma^2 I)`` (Definition 1). Every function here handles ONE regression, or
one agent's per-action set of regressions that share a single noise precision ``beta``.
Seeds and hyperparameter points are added by the caller with ``jax.vmap``.

Dimension letters: ``N`` rows passed in, ``M`` rows that count (the mask's ones), ``D``
feature dim, ``A`` actions.

Layouts accepted by every data function:

* single: ``phi [N, D]``, ``y [N]``, ``prior_mean [D]``, ``mask [N]``;
* per-action, one shared beta: ``phi [A, N, D]``, ``y [A, N]``, ``prior_mean [A, D]``,
  ``mask [A, N]``. These are ``A`` independent regressions (``phi(s, a) = onehot(a) kron
  phi(s)`` makes the Gram matrix block diagonal) whose beta update pools their sums.

Numerics (:mod:`ipblr_jax._spectrum`). Each call forms one Gram matrix
``G = Phi^T Phi`` and one eigendecomposition ``G = V diag(lam) V^T`` per regression;
every beta iteration is then O(D) for the mean and the trace and O(N D) for the
residual (DESIGN.md section 1). Eigenvalues at or below ``4 * eps(dtype) * max(lam)``
are treated as exactly zero, and so is the projection of the data on their
eigenvectors: the posterior never moves along a direction the data did not see.
``M - gamma`` is computed as ``(M - rank) + sum 1 / (1 + x)``. The computation runs in
the inputs' floating dtype, promoted to at least float32: float32 on device by default,
float64 when the caller enables x64 and passes float64 arrays. All products use
``Precision.HIGHEST`` so that GPUs do not drop to TF32.
"""

from __future__ import annotations

from numbers import Real
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.typing import ArrayLike

from ipblr_jax._spectrum import HIGHEST, Spectrum, Stats, all_stats, spectra

BETA_MIN = 1e-6
BETA_MAX = 1e8
RULES = ("paper", "mackay")


class BLRPosterior(NamedTuple):
    """The posterior ``N(m', S')`` of paper eq (7), with its eigenbasis for cheap draws.

    Attributes:
        mean: ``[..., D]`` posterior mean ``m'``.
        cov: ``[..., D, D]`` posterior covariance ``S' = (I / sigma^2 + beta G)^-1``.
        eigvecs: ``[..., D, D]`` orthonormal eigenvectors ``V`` of ``S'`` (columns).
        stddev: ``[..., D]`` square roots of the eigenvalues of ``S'``,
            ``sigma / sqrt(1 + sigma^2 beta lam)``; ``S' = V diag(stddev^2) V^T``.
    """

    mean: jax.Array
    cov: jax.Array
    eigvecs: jax.Array
    stddev: jax.Array


class FixedPointHistory(NamedTuple):
    """Per-iteration record of Algorithm 2; entry ``k`` is taken at ``beta_k``.

    Attributes:
        beta: ``[num_iters + 1]``; ``beta[0]`` is the initial beta, ``beta[-1]`` the result.
        mse: ``[num_iters + 1]`` ``||y - Phi m'(beta_k)||^2 / M``, pooled over actions.
        trace: ``[num_iters + 1]`` ``T = Tr(Phi S'(beta_k) Phi^T)``, pooled over actions.
        log_evidence: ``[num_iters + 1]`` ``log p(y | beta_k)``, summed over actions.
        prior_mse: ``[]`` ``||y - Phi m_p||^2 / M``, the MSE of the prior mean itself.
    """

    beta: jax.Array
    mse: jax.Array
    trace: jax.Array
    log_evidence: jax.Array
    prior_mse: jax.Array


def _is_number(value) -> bool:
    return isinstance(value, Real) or (
        isinstance(value, np.ndarray) and value.ndim == 0
    )


def _check_scalar(name: str, value) -> None:
    """Plain numbers must be positive; arrays must be scalars (traced ones are not read)."""
    if _is_number(value):
        if not float(value) > 0:
            raise ValueError(f"{name} must be a positive number, got {value!r}")
        return
    shape = jnp.shape(value)
    if shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {shape}")


def _check_layout(phi, y, prior_mean, mask) -> bool:
    """Validates shapes; returns True for the per-action ``[A, N, D]`` layout."""
    phi_shape = jnp.shape(phi)
    if len(phi_shape) not in (2, 3):
        raise ValueError(f"phi must be [N, D] or [A, N, D], got shape {phi_shape}")
    lead = phi_shape[:-1]
    expected = {"y": lead, "prior_mean": phi_shape[:-2] + phi_shape[-1:]}
    if mask is not None:
        expected["mask"] = lead
    given = {"y": y, "prior_mean": prior_mean, "mask": mask}
    for name, shape in expected.items():
        if jnp.shape(given[name]) != shape:
            raise ValueError(
                f"{name} must have shape {shape} for phi of shape {phi_shape}, "
                f"got {jnp.shape(given[name])}"
            )
    return len(phi_shape) == 3


def _check_iteration(num_iters, rule, beta_min, beta_max) -> None:
    if not isinstance(num_iters, int) or num_iters < 0:
        raise ValueError(f"num_iters must be a non-negative int, got {num_iters!r}")
    if rule not in RULES:
        raise ValueError(f"rule must be one of {RULES}, got {rule!r}")
    if not 0 < beta_min <= beta_max:
        raise ValueError(
            f"need 0 < beta_min <= beta_max, got beta_min={beta_min}, beta_max={beta_max}"
        )


def _check_beta_prior(nu, s0) -> None:
    if _is_number(nu) and not float(nu) >= 0:
        raise ValueError(f"beta_prior_nu must be >= 0, got {nu!r}")
    if not _is_number(nu) and jnp.shape(nu) != ():
        raise ValueError(f"beta_prior_nu must be a scalar, got shape {jnp.shape(nu)}")
    _check_scalar("beta_prior_s0", s0)


def _prepare(phi, y, prior_mean, sigma, beta, mask):
    """Checks arguments and returns per-action arrays ``[A, N, D]`` in the compute dtype."""
    per_action = _check_layout(phi, y, prior_mean, mask)
    _check_scalar("sigma", sigma)
    _check_scalar("beta", beta)
    dtype = jnp.result_type(
        jnp.asarray(phi).dtype,
        jnp.asarray(y).dtype,
        jnp.asarray(prior_mean).dtype,
        jnp.float32,
    )
    phi = jnp.asarray(phi, dtype)
    y = jnp.asarray(y, dtype)
    prior_mean = jnp.asarray(prior_mean, dtype)
    keep = jnp.ones(y.shape, bool) if mask is None else jnp.asarray(mask) > 0
    if not per_action:
        phi, y, prior_mean, keep = phi[None], y[None], prior_mean[None], keep[None]
    sigma = jnp.asarray(sigma, dtype)
    beta = jnp.asarray(beta, dtype)
    return per_action, phi, y, prior_mean, keep, sigma, beta


class BetaPrior(NamedTuple):
    """The hyperprior ``beta ~ Gamma(nu / 2, rate nu s0^2 / 2)`` as pseudo-data.

    Its log density in beta, ``(nu / 2 - 1) log beta - nu s0^2 beta / 2``, adds
    ``rows = nu - 2`` rows and ``sq = nu s0^2`` squared residual to the beta update:
    the fixed point becomes ``beta (T + R + sq) = M + rows`` (README's Deviations).
    ``nu = 0`` is no prior at all (``rows = sq = 0``, so every update is bit for bit
    the one without it), not the ``nu -> 0`` limit (Jeffreys' ``1 / beta``).
    """

    rows: jax.Array
    sq: jax.Array

    @classmethod
    def make(cls, nu, s0, dtype) -> BetaPrior:
        nu, s0 = jnp.asarray(nu, dtype), jnp.asarray(s0, dtype)
        return cls(rows=jnp.where(nu > 0, nu - 2, 0).astype(dtype), sq=nu * s0**2)

    def bound(self, num_rows) -> jax.Array:
        """``(M + nu - 2) / (nu s0^2)``: the beta of an exact fit; inf without a prior."""
        safe = jnp.where(self.sq > 0, self.sq, 1)
        return jnp.where(self.sq > 0, (num_rows + self.rows) / safe, jnp.inf)


def _next_beta(stats: Stats, num_rows, beta, rule, beta_min, beta_max, prior):
    """One pooled beta update: eq (16) (``paper``) or MacKay's ``(M - gamma) / R``, each
    with the hyperprior's pseudo-rows (none when ``nu = 0``)."""
    sq_residual = jnp.sum(stats.sq_residual)
    if rule == "paper":
        # Tr(Sigma_y) with Sigma_y = I / beta + Phi S' Phi^T, the posterior predictive;
        # with the prior, a half-damped EM step in 1 / beta towards
        # (T + R + nu s0^2) / (M + nu - 2).
        rows = num_rows + prior.rows
        spread = rows / beta + jnp.sum(stats.trace) + sq_residual + prior.sq
        new = 2 * rows / spread
    else:
        dof_left = jnp.sum(stats.dof_left) + prior.rows
        sq = sq_residual + prior.sq
        new = jnp.where(sq > 0, dof_left / jnp.where(sq > 0, sq, 1), beta_max)
    new = jnp.where(num_rows > 0, new, beta)  # no data: nothing to learn
    return jnp.clip(new, beta_min, beta_max)


def _posterior(spec: Spectrum, stats: Stats) -> BLRPosterior:
    eigvecs = spec.eigvecs
    cov = jnp.einsum(
        "...ij,...j,...kj->...ik", eigvecs, stats.stddev**2, eigvecs, precision=HIGHEST
    )
    return BLRPosterior(mean=stats.mean, cov=cov, eigvecs=eigvecs, stddev=stats.stddev)


def _squeeze(tree, per_action: bool):
    return tree if per_action else jax.tree.map(lambda a: a[0], tree)


def blr_update(
    phi: ArrayLike,
    y: ArrayLike,
    prior_mean: ArrayLike,
    sigma: ArrayLike,
    beta: ArrayLike,
    mask: ArrayLike | None = None,
) -> BLRPosterior:
    """The IP-BLR posterior, paper eq (7) with the prior ``N(prior_mean, sigma^2 I)``.

    ``S' = (I / sigma^2 + beta Phi^T Phi)^-1``, ``m' = S' (m_p / sigma^2 + beta Phi^T y)``.

    Args:
        phi: ``[N, D]`` features, or ``[A, N, D]`` for A per-action regressions.
        y: ``[N]`` (or ``[A, N]``) regression targets.
        prior_mean: ``[D]`` (or ``[A, D]``) prior mean ``m_p``.
        sigma: scalar prior standard deviation, ``> 0``.
        beta: scalar noise precision, ``> 0``.
        mask: optional ``[N]`` (or ``[A, N]``) row weights in {0, 1}; a zero row is
            exactly a dropped row.

    Returns:
        The posterior; its fields have a leading ``A`` axis in the per-action layout.
    """
    per_action, phi, y, prior_mean, keep, sigma, beta = _prepare(
        phi, y, prior_mean, sigma, beta, mask
    )
    spec = spectra(phi, y, prior_mean, keep)
    return _squeeze(_posterior(spec, all_stats(spec, sigma, beta)), per_action)


def log_evidence(
    phi: ArrayLike,
    y: ArrayLike,
    prior_mean: ArrayLike,
    sigma: ArrayLike,
    beta: ArrayLike,
    mask: ArrayLike | None = None,
) -> jax.Array:
    """``log p(y | beta)``, the marginal likelihood ``N(y; Phi m_p, I / beta + sigma^2 Phi Phi^T)``.

    Bishop (2006) eq 3.86 with the prior ``N(m_p, sigma^2 I)``; the corrected reading of
    paper eq (14). In the per-action layout it is the sum over the A regressions.

    Args: as :func:`blr_update`.

    Returns:
        ``[]`` the log evidence.
    """
    _, phi, y, prior_mean, keep, sigma, beta = _prepare(
        phi, y, prior_mean, sigma, beta, mask
    )
    return jnp.sum(
        all_stats(spectra(phi, y, prior_mean, keep), sigma, beta).log_evidence
    )


def beta_fixed_point(
    phi: ArrayLike,
    y: ArrayLike,
    prior_mean: ArrayLike,
    sigma: ArrayLike,
    beta: ArrayLike,
    *,
    num_iters: int = 20,
    rule: str = "paper",
    mask: ArrayLike | None = None,
    beta_min: float = BETA_MIN,
    beta_max: float = BETA_MAX,
    beta_prior_nu: ArrayLike = 0.0,
    beta_prior_s0: ArrayLike = 1.0,
) -> tuple[jax.Array, BLRPosterior, FixedPointHistory]:
    """Algorithm 2: alternate the posterior (eq 7) and the noise precision update.

    ``rule="paper"`` is eq (16), ``beta <- 2M / (Tr(Sigma_y) + ||y - Phi m'||^2)`` with
    ``Sigma_y = I / beta + Phi S' Phi^T`` (a half-damped EM step in ``1 / beta``; the
    evidence never decreases). ``rule="mackay"`` is ``beta <- (M - gamma) / R`` with
    ``gamma = sum x / (1 + x)`` (Bishop eq 3.95). Both have the evidence's stationary point
    ``beta (T + R) = M`` as their fixed point. In the per-action layout one beta is shared,
    built from sums pooled over the actions. beta is clipped to ``[beta_min, beta_max]``
    after every update.

    With ``beta_prior_nu > 0`` a hyperprior ``beta ~ Gamma(nu / 2, rate nu s0^2 / 2)``
    (:class:`BetaPrior`: ``nu`` pseudo-rows of noise variance ``s0^2``) turns both into
    updates towards the maximum of evidence + log prior, ``beta (T + R + nu s0^2) =
    M + nu - 2``, which stays below ``(M + nu - 2) / (nu s0^2)`` however well the data
    fit (the paper's rule stays an EM step, so evidence + log prior never decreases).

    Args:
        phi, y, prior_mean, mask: as :func:`blr_update`.
        sigma: scalar prior standard deviation, ``> 0``.
        beta: scalar initial noise precision, ``> 0`` (warm start from the last update).
        num_iters: static number of beta updates, ``>= 0``.
        rule: ``"paper"`` or ``"mackay"``.
        beta_min, beta_max: static clipping bounds for beta.
        beta_prior_nu: scalar ``nu >= 0``, the hyperprior's pseudo-rows (0: none).
        beta_prior_s0: scalar ``s0 > 0``, their noise standard deviation.

    Returns:
        ``(beta, posterior, history)``: the final ``[]`` beta, the posterior AT that beta,
        and the :class:`FixedPointHistory` with ``[num_iters + 1]`` arrays.
    """
    _check_iteration(num_iters, rule, beta_min, beta_max)
    per_action, phi, y, prior_mean, keep, sigma, beta = _prepare(
        phi, y, prior_mean, sigma, beta, mask
    )
    _check_beta_prior(beta_prior_nu, beta_prior_s0)
    prior = BetaPrior.make(beta_prior_nu, beta_prior_s0, beta.dtype)
    beta = jnp.clip(beta, beta_min, beta_max)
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
        new = _next_beta(stats, num_rows, beta, rule, beta_min, beta_max, prior)
        return new, history

    empty = jnp.zeros(num_iters + 1, beta.dtype)
    history = FixedPointHistory(
        empty, empty, empty, empty, jnp.sum(spec.prior_sq_residual) / safe_rows
    )
    beta, history = lax.fori_loop(0, num_iters, body, (beta, history))
    stats = all_stats(spec, sigma, beta)
    history = record(history, num_iters, beta, stats)
    return beta, _squeeze(_posterior(spec, stats), per_action), history
