"""An independent float64 NumPy reference for ``ipblr_jax.blr``, written plainly.

Nothing here imports ``ipblr_jax``. Every quantity is computed the textbook way, with
explicit inverses and the ``M x M`` marginal covariance, so that it shares no numerics
with the eigendecomposition used by the library:

* posterior (paper eq 7): ``S' = inv(I / sigma^2 + beta Phi^T Phi)``,
  ``m' = S' (m_p / sigma^2 + beta Phi^T y)``;
* log evidence: ``y ~ N(Phi m_p, C)`` with ``C = I / beta + sigma^2 Phi Phi^T``
  (Bishop 2006 eq 3.86, the corrected paper eq 14);
* beta updates: eq (16)
  ``beta <- 2M / (M / beta + Tr(Phi S' Phi^T) + ||y - Phi m'||^2)``, and MacKay's
  ``beta <- (M - gamma) / R`` with ``gamma = Tr(beta G S')``;
* KL divergences from the generic Gaussian formula;
* the full-covariance prior ``N(m_p, S0)``: ``S' = inv(inv(S0) + beta Phi^T Phi)``,
  ``m' = S' (inv(S0) m_p + beta Phi^T y)``, the evidence
  ``N(y; Phi m_p, I / beta + Phi S0 Phi^T)``, and sequential Bayes one row at a time
  (the last posterior as the next prior).

The per-action layout (``phi [A, N, D]``, ``y [A, N]``, ``prior_mean [A, D]``,
``mask [A, N]``) is handled as A separate regressions on the rows the mask keeps, which
are dropped physically (never masked), with one beta from sums pooled over actions.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

BETA_MIN = 1e-6
BETA_MAX = 1e8


class Regression(NamedTuple):
    """One regression's kept rows, in float64."""

    phi: np.ndarray  # [M, D]
    y: np.ndarray  # [M]
    prior_mean: np.ndarray  # [D]


class Posterior(NamedTuple):
    mean: np.ndarray  # [D]
    cov: np.ndarray  # [D, D]


class History(NamedTuple):
    beta: np.ndarray  # [num_iters + 1]
    mse: np.ndarray
    trace: np.ndarray
    log_evidence: np.ndarray
    prior_mse: float


def split(phi, y, prior_mean, mask=None) -> list[Regression]:
    """The regressions of either layout, with masked rows removed."""
    phi = np.asarray(phi, np.float64)
    y = np.asarray(y, np.float64)
    prior_mean = np.asarray(prior_mean, np.float64)
    if phi.ndim == 2:
        phi, y, prior_mean = phi[None], y[None], prior_mean[None]
        mask = None if mask is None else np.asarray(mask)[None]
    regressions = []
    for a in range(phi.shape[0]):
        keep = np.ones(y.shape[1], bool) if mask is None else np.asarray(mask[a]) > 0
        regressions.append(Regression(phi[a][keep], y[a][keep], prior_mean[a]))
    return regressions


def posterior(reg: Regression, sigma: float, beta: float) -> Posterior:
    """Paper eq (7) with the prior ``N(m_p, sigma^2 I)``, by explicit inversion."""
    num_features = reg.phi.shape[1]
    precision = np.eye(num_features) / sigma**2 + beta * reg.phi.T @ reg.phi
    cov = np.linalg.inv(precision)
    cov = 0.5 * (cov + cov.T)
    mean = cov @ (reg.prior_mean / sigma**2 + beta * reg.phi.T @ reg.y)
    return Posterior(mean, cov)


def log_evidence_one(reg: Regression, sigma: float, beta: float) -> float:
    """``log N(y; Phi m_p, I / beta + sigma^2 Phi Phi^T)``, via the M x M covariance."""
    num_rows = reg.phi.shape[0]
    if num_rows == 0:
        return 0.0
    marginal_cov = np.eye(num_rows) / beta + sigma**2 * reg.phi @ reg.phi.T
    residual = reg.y - reg.phi @ reg.prior_mean
    sign, logdet = np.linalg.slogdet(marginal_cov)
    assert sign > 0
    quad = residual @ np.linalg.solve(marginal_cov, residual)
    return -0.5 * (num_rows * np.log(2 * np.pi) + logdet + quad)


def log_evidence(phi, y, prior_mean, sigma, beta, mask=None) -> float:
    """The log evidence summed over the regressions of either layout."""
    regs = split(phi, y, prior_mean, mask)
    return float(sum(log_evidence_one(reg, sigma, beta) for reg in regs))


def blr_update(phi, y, prior_mean, sigma, beta, mask=None) -> Posterior:
    """The posterior of either layout; stacked ``[A, ...]`` in the per-action one."""
    regs = split(phi, y, prior_mean, mask)
    posts = [posterior(reg, sigma, beta) for reg in regs]
    if np.ndim(phi) == 2:
        return posts[0]
    return Posterior(
        np.stack([p.mean for p in posts]), np.stack([p.cov for p in posts])
    )


def _pooled(regs, sigma, beta):
    """Pooled ``M``, ``T = sum Tr(Phi S' Phi^T)``, ``R = sum ||y - Phi m'||^2``, gamma.

    ``Tr(Phi S' Phi^T)`` and ``Tr(beta G S')`` are computed as sums of elementwise
    products, the same traces without forming the ``M x M`` matrix.
    """
    num_rows = trace = sq_residual = gamma = 0.0
    for reg in regs:
        post = posterior(reg, sigma, beta)
        num_rows += reg.phi.shape[0]
        trace += np.sum((reg.phi @ post.cov) * reg.phi)
        sq_residual += np.sum((reg.y - reg.phi @ post.mean) ** 2)
        gamma += beta * np.sum((reg.phi.T @ reg.phi) * post.cov)
    return num_rows, trace, sq_residual, gamma


def next_beta(regs, sigma, beta, rule, beta_min=BETA_MIN, beta_max=BETA_MAX) -> float:
    """One pooled beta update, eq (16) (``paper``) or MacKay's (``mackay``), clipped."""
    num_rows, trace, sq_residual, gamma = _pooled(regs, sigma, beta)
    if num_rows == 0:
        new = beta
    elif rule == "paper":
        new = 2 * num_rows / (num_rows / beta + trace + sq_residual)
    elif rule == "mackay":
        new = (num_rows - gamma) / sq_residual if sq_residual > 0 else beta_max
    else:
        raise ValueError(rule)
    return float(np.clip(new, beta_min, beta_max))


def beta_fixed_point(  # noqa: PLR0913 - Algorithm 2's inputs, options by keyword
    phi,
    y,
    prior_mean,
    sigma,
    beta,
    *,
    num_iters=20,
    rule="paper",
    mask=None,
    beta_min=BETA_MIN,
    beta_max=BETA_MAX,
    with_evidence=True,
):
    """Algorithm 2, plainly: returns ``(beta, posterior, history)``.

    ``with_evidence=False`` skips the ``M x M`` evidence in the history (NaN there).
    """
    regs = split(phi, y, prior_mean, mask)
    total_rows = sum(reg.phi.shape[0] for reg in regs)
    safe_rows = max(total_rows, 1)
    prior_sq = sum(np.sum((r.y - r.phi @ r.prior_mean) ** 2) for r in regs)
    beta = float(np.clip(beta, beta_min, beta_max))
    betas, mses, traces, evidences = [], [], [], []
    for k in range(num_iters + 1):
        _, trace, sq_residual, _ = _pooled(regs, sigma, beta)
        betas.append(beta)
        mses.append(sq_residual / safe_rows)
        traces.append(trace)
        evidences.append(
            sum(log_evidence_one(r, sigma, beta) for r in regs)
            if with_evidence
            else np.nan
        )
        if k < num_iters:
            beta = next_beta(regs, sigma, beta, rule, beta_min, beta_max)
    history = History(
        np.array(betas),
        np.array(mses),
        np.array(traces),
        np.array(evidences),
        prior_sq / safe_rows,
    )
    return beta, blr_update(phi, y, prior_mean, sigma, beta, mask), history


def gaussian_kl(mean_q, cov_q, mean_p, cov_p) -> float:
    """``KL(N(mean_q, cov_q) || N(mean_p, cov_p))``, the generic formula."""
    dim = mean_q.shape[0]
    cov_p_inv = np.linalg.inv(cov_p)
    diff = mean_p - mean_q
    _, logdet_p = np.linalg.slogdet(cov_p)
    _, logdet_q = np.linalg.slogdet(cov_q)
    return 0.5 * (
        np.trace(cov_p_inv @ cov_q)
        + diff @ cov_p_inv @ diff
        - dim
        + logdet_p
        - logdet_q
    )


def kl_posterior_prior(post: Posterior, prior_mean, sigma) -> np.ndarray:
    """``KL(N(m', S') || N(m_p, sigma^2 I))``, one per regression."""
    mean = np.atleast_2d(post.mean)
    cov = post.cov.reshape((-1,) + post.cov.shape[-2:])
    prior_mean = np.atleast_2d(np.asarray(prior_mean, np.float64))
    dim = mean.shape[-1]
    kls = [
        gaussian_kl(m, c, mp, sigma**2 * np.eye(dim))
        for m, c, mp in zip(mean, cov, prior_mean, strict=True)
    ]
    return np.array(kls).reshape(np.shape(post.mean)[:-1])


def kl_predictive(phi, post: Posterior, prior_mean, sigma, beta) -> np.ndarray:
    """Per-row ``KL(N(m'^T phi, v_P) || N(m_p^T phi, v_J))``, as a 1-D Gaussian KL."""
    phi = np.asarray(phi, np.float64)
    single = phi.ndim == 2
    phis = phi[None] if single else phi
    means = np.atleast_2d(post.mean)
    covs = post.cov.reshape((-1,) + post.cov.shape[-2:])
    prior_means = np.atleast_2d(np.asarray(prior_mean, np.float64))
    out = []
    for p, m, c, mp in zip(phis, means, covs, prior_means, strict=True):
        rows = []
        for row in p:
            var_post = 1 / beta + row @ c @ row
            var_prior = 1 / beta + sigma**2 * row @ row
            kl = gaussian_kl(
                np.array([row @ m]),
                np.array([[var_post]]),
                np.array([row @ mp]),
                np.array([[var_prior]]),
            )
            rows.append(kl)
        out.append(rows)
    out = np.array(out)
    return out[0] if single else out


# ----------------------------------------------------------------- full covariance


def posterior_full(phi, y, prior_mean, prior_cov, beta) -> Posterior:
    """The conjugate posterior with the prior ``N(m_p, S0)``, by explicit inversion:
    ``S' = inv(inv(S0) + beta Phi^T Phi)``, ``m' = S' (inv(S0) m_p + beta Phi^T y)``."""
    phi = np.asarray(phi, np.float64)
    y = np.asarray(y, np.float64)
    prior_mean = np.asarray(prior_mean, np.float64)
    prior_precision = np.linalg.inv(np.asarray(prior_cov, np.float64))
    cov = np.linalg.inv(prior_precision + beta * phi.T @ phi)
    cov = 0.5 * (cov + cov.T)
    mean = cov @ (prior_precision @ prior_mean + beta * phi.T @ y)
    return Posterior(mean, cov)


def sequential_full(phi, y, prior_mean, prior_cov, beta) -> Posterior:
    """:func:`posterior_full` one row at a time, each posterior the next row's prior
    (exact sequential Bayes: the same posterior as all rows at once)."""
    post = Posterior(np.asarray(prior_mean, np.float64), np.asarray(prior_cov))
    for row, target in zip(np.asarray(phi), np.asarray(y), strict=True):
        post = posterior_full(row[None], [target], post.mean, post.cov, beta)
    return post


def log_evidence_full(phi, y, prior_mean, prior_cov, beta) -> float:
    """``log N(y; Phi m_p, I / beta + Phi S0 Phi^T)``, via the M x M covariance."""
    phi = np.asarray(phi, np.float64)
    num_rows = phi.shape[0]
    marginal_cov = np.eye(num_rows) / beta + phi @ np.asarray(prior_cov) @ phi.T
    residual = np.asarray(y, np.float64) - phi @ np.asarray(prior_mean, np.float64)
    sign, logdet = np.linalg.slogdet(marginal_cov)
    assert sign > 0
    quad = residual @ np.linalg.solve(marginal_cov, residual)
    return -0.5 * (num_rows * np.log(2 * np.pi) + logdet + quad)


def kl_predictive_full(phi, post: Posterior, prior_mean, prior_cov, beta):
    """Per-row ``KL(N(m'^T phi, v_P) || N(m_p^T phi, v_J))`` with
    ``v_J = 1 / beta + phi^T S0 phi``, as a 1-D Gaussian KL."""
    rows = []
    for row in np.asarray(phi, np.float64):
        var_post = 1 / beta + row @ post.cov @ row
        var_prior = 1 / beta + row @ np.asarray(prior_cov) @ row
        rows.append(
            gaussian_kl(
                np.array([row @ post.mean]),
                np.array([[var_post]]),
                np.array([row @ np.asarray(prior_mean, np.float64)]),
                np.array([[var_prior]]),
            )
        )
    return np.array(rows)
