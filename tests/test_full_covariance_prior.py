"""The full-covariance prior ``FullCovariancePrior(mean, cov)`` and the rank-one update,
against the float64 conjugate formulas of tests/reference.py (explicit inverses, the
``M x M`` evidence), never against the library itself.

Tolerances are float32's on well-conditioned problems (D = 6, 40 rows, a prior
covariance with eigenvalues in [0.3, 3]): means to atol 1e-4, covariances to atol 1e-5,
the log evidence and the KLs to rtol 1e-4.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference

from ipblr_jax import (
    BLRPosterior,
    FullCovariancePrior,
    IsotropicPrior,
    beta_fixed_point,
    blr_update,
    kl_posterior_prior,
    kl_predictive,
    log_evidence,
    posterior_covariance,
    rank_one_update,
)

D, ROWS, BETA = 6, 40, 2.5


def spd(rng, dim: int) -> np.ndarray:
    """A random covariance with eigenvalues in [0.3, 3]."""
    basis, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    return (basis * rng.uniform(0.3, 3.0, dim)) @ basis.T


def problem(rng, actions: int = 0):
    """``(phi, y, mean, cov)`` float32; ``actions``: the per-action layout."""
    lead = (actions,) if actions else ()
    phi = rng.normal(size=(*lead, ROWS, D))
    y = rng.normal(size=(*lead, ROWS))
    mean = rng.normal(size=(*lead, D))
    cov = np.stack([spd(rng, D) for _ in range(max(actions, 1))])
    cov = cov if actions else cov[0]
    return tuple(np.asarray(x, np.float32) for x in (phi, y, mean, cov))


def test_blr_update_is_the_conjugate_posterior(rng):
    """One regression: ``S' = inv(inv(S0) + beta Phi^T Phi)``, ``m' = S' (inv(S0) m_p +
    beta Phi^T y)`` (float64, explicit inverses); the KLs too."""
    phi, y, mean, cov = problem(rng)
    prior = FullCovariancePrior(jnp.asarray(mean), jnp.asarray(cov))
    post = jax.jit(blr_update)(phi, y, prior, BETA)
    expected = reference.posterior_full(phi, y, mean, cov, BETA)
    np.testing.assert_allclose(post.mean, expected.mean, atol=1e-4)
    np.testing.assert_allclose(posterior_covariance(post), expected.cov, atol=1e-5)
    kl = reference.gaussian_kl(expected.mean, expected.cov, mean, cov.astype(float))
    assert float(kl_posterior_prior(post, prior)) == pytest.approx(kl, rel=1e-4)
    rows = reference.kl_predictive_full(phi, expected, mean, cov, BETA)
    np.testing.assert_allclose(kl_predictive(phi, post, prior, BETA), rows, rtol=1e-4)
    evidence = reference.log_evidence_full(phi, y, mean, cov, BETA)
    assert float(log_evidence(phi, y, prior, BETA)) == pytest.approx(evidence, rel=1e-5)


def test_per_action_layout_with_a_mask(rng):
    """``[A, N, D]`` with a mask: each action's posterior is the float64 one on its kept
    rows, under its own prior covariance."""
    phi, y, mean, cov = problem(rng, actions=3)
    mask = rng.random((3, ROWS)) < 0.6
    prior = FullCovariancePrior(mean, cov)
    post = blr_update(phi, y, prior, BETA, mask)
    cov_post = posterior_covariance(post)
    for a in range(3):
        keep = mask[a]
        expected = reference.posterior_full(
            phi[a][keep], y[a][keep], mean[a], cov[a], BETA
        )
        np.testing.assert_allclose(post.mean[a], expected.mean, atol=1e-4)
        np.testing.assert_allclose(cov_post[a], expected.cov, atol=1e-5)


def test_fixed_point_history_is_the_full_prior_evidence(rng):
    """beta_fixed_point with a full-covariance prior: every recorded log evidence is
    the float64 ``N(y; Phi m_p, I / beta_k + Phi S0 Phi^T)`` at the recorded beta_k,
    and the final posterior is the conjugate one at the final beta."""
    phi, y, mean, cov = problem(rng)
    prior = FullCovariancePrior(mean, cov)
    beta, post, history = beta_fixed_point(phi, y, prior, 1.0, num_iters=5)
    assert float(history.beta[-1]) == float(beta) != 1.0
    for b, evidence in zip(history.beta, history.log_evidence, strict=True):
        expected = reference.log_evidence_full(phi, y, mean, cov, float(b))
        assert float(evidence) == pytest.approx(expected, rel=1e-5)
    expected = reference.posterior_full(phi, y, mean, cov, float(beta))
    np.testing.assert_allclose(post.mean, expected.mean, atol=1e-4)


def test_an_isotropic_full_prior_is_the_isotropic_prior(rng):
    """``FullCovariancePrior(m, sigma^2 I)`` gives ``IsotropicPrior(m, sigma)``'s
    posterior (mean and covariance) and evidence."""
    phi, y, mean, _ = problem(rng)
    full = FullCovariancePrior(mean, 0.49 * np.eye(D, dtype=np.float32))
    iso = IsotropicPrior(mean, 0.7)
    one, two = blr_update(phi, y, full, BETA), blr_update(phi, y, iso, BETA)
    np.testing.assert_allclose(one.mean, two.mean, atol=1e-5)
    np.testing.assert_allclose(
        posterior_covariance(one), posterior_covariance(two), atol=1e-6
    )
    assert float(log_evidence(phi, y, full, BETA)) == pytest.approx(
        float(log_evidence(phi, y, iso, BETA)), rel=1e-6
    )


def scan_rank_one(post, phi, y, beta, zero_mean=False):
    def body(post, row):
        prior_mean = jnp.zeros_like(post.mean) if zero_mean else None
        return rank_one_update(post, row[0], row[1], beta, prior_mean), None

    rows = (jnp.asarray(phi), jnp.asarray(y))
    return jax.lax.scan(body, post, rows)[0]


def test_rank_one_updates_are_sequential_bayes(rng):
    """Forty rank-one updates from ``N(m_p, S0)`` (as a factor) equal the float64
    posterior of all the rows at once, and the library's batch update with
    ``FullCovariancePrior(m_p, S0)``; with a zero prior mean at each update, the mean
    is the one row's posterior under ``N(0, S)``, ``S`` the covariance before it."""
    phi, y, mean, cov = problem(rng)
    start = BLRPosterior(mean, np.linalg.cholesky(cov), np.ones(D, np.float32))
    post = jax.jit(scan_rank_one)(start, phi, y, BETA)
    expected = reference.posterior_full(phi, y, mean, cov, BETA)
    np.testing.assert_allclose(post.mean, expected.mean, atol=1e-4)
    np.testing.assert_allclose(posterior_covariance(post), expected.cov, atol=1e-5)
    batch = blr_update(phi, y, FullCovariancePrior(mean, cov), BETA)
    np.testing.assert_allclose(post.mean, batch.mean, atol=1e-4)
    zero = scan_rank_one(start, phi, y, BETA, zero_mean=True)
    before = reference.posterior_full(phi[:-1], y[:-1], mean, cov, BETA).cov
    last = reference.posterior_full(phi[-1:], y[-1:], np.zeros(D), before, BETA)
    np.testing.assert_allclose(zero.mean, last.mean, atol=1e-5)
    np.testing.assert_allclose(posterior_covariance(zero), expected.cov, atol=1e-5)


@pytest.mark.parametrize(
    "prior, match",
    [
        (FullCovariancePrior(np.zeros(D), np.eye(D + 1)), "prior.cov must have shape"),
        (FullCovariancePrior(np.zeros(D + 1), np.eye(D)), "prior.mean must have shape"),
        ((np.zeros(D), np.eye(D)), "FullCovariancePrior\\(mean, cov\\), got tuple"),
    ],
)
def test_bad_full_priors_are_named(prior, match):
    phi, y = np.ones((4, D), np.float32), np.ones(4, np.float32)
    with pytest.raises(ValueError, match=match):
        blr_update(phi, y, prior, BETA)
