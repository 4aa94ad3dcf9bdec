"""Tests of ``ipblr_jax.blr``: float64 oracle, properties, stress, transforms, errors.

Compilation dominates the run time, so every API function is jitted once at module
level and the tests reuse a handful of shapes: cases differ in data, not in shapes.
"""

from __future__ import annotations

import functools
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference as ref
import scipy.optimize
from conftest import make_features, make_per_action, make_regression

from ipblr_jax import (
    BETA_MAX,
    BETA_MIN,
    RULES,
    BetaPrior,
    BLRPosterior,
    IsotropicPrior,
    beta_fixed_point,
    blr_update,
    kl_posterior_prior,
    kl_predictive,
    log_evidence,
    posterior_covariance,
    thompson_sample,
)

fixed_point = jax.jit(beta_fixed_point, static_argnames=("num_iters", "rule"))
update = jax.jit(blr_update)
covariance = jax.jit(posterior_covariance)
evidence = jax.jit(log_evidence)
kl_prior = jax.jit(kl_posterior_prior)
kl_rows = jax.jit(kl_predictive)
draws = jax.jit(jax.vmap(thompson_sample, in_axes=(0, None)))

# Tolerances of the float32 library against the float64 reference (issue #2).
BETA_RTOL = 1e-4  # beta, and the history's beta, MSE and trace
MEAN_RTOL = 1e-4  # ||m - m_ref|| / ||m_ref||
COV_TOL = 1e-3  # max |S - S_ref| / max |S_ref|
COV64_TOL = 1e-12  # the same, the library in float64 (x64); observed up to 2e-14
EVIDENCE_RTOL = 1e-4  # |L - L_ref| / (|L_ref| + M)
KL_RTOL = 1e-4  # |KL - KL_ref| / (KL_ref + 1)


def f32(*arrays):
    return tuple(np.float32(a) for a in arrays)


def p32(prior_mean, sigma, beta):
    """``(IsotropicPrior(prior_mean, sigma), beta)``, sigma and beta in float32."""
    return IsotropicPrior(prior_mean, np.float32(sigma)), np.float32(beta)


def relative(a, b):
    return np.abs(np.asarray(a, np.float64) - b) / np.abs(b)


def assert_mean_close(mean, mean_ref, rtol=MEAN_RTOL):
    mean = np.asarray(mean, np.float64)
    err = np.linalg.norm(mean - mean_ref) / np.linalg.norm(mean_ref)
    assert err <= rtol, f"mean off by {err:.2e} (norm-relative), allowed {rtol:.0e}"


def assert_cov_close(cov, cov_ref, tol=COV_TOL):
    err = np.max(np.abs(np.asarray(cov, np.float64) - cov_ref)) / np.max(
        np.abs(cov_ref)
    )
    assert err <= tol, f"cov off by {err:.2e} of its largest entry, allowed {tol:.0e}"


def assert_history_close(history, history_ref, num_rows, evidence_too=True):
    np.testing.assert_allclose(history.beta, history_ref.beta, rtol=BETA_RTOL)
    np.testing.assert_allclose(history.mse, history_ref.mse, rtol=BETA_RTOL)
    np.testing.assert_allclose(history.trace, history_ref.trace, rtol=BETA_RTOL)
    np.testing.assert_allclose(history.prior_mse, history_ref.prior_mse, rtol=1e-5)
    if evidence_too:
        err = np.abs(
            np.asarray(history.log_evidence, np.float64) - history_ref.log_evidence
        )
        scale = np.abs(history_ref.log_evidence) + num_rows
        assert np.all(err <= EVIDENCE_RTOL * scale), np.max(err / scale)


# ------------------------------------------------------------------------- oracles

# (sigma, beta): the corners of sigma in [0.01, 10] and beta in [0.1, 1e4], and inside.
ORACLE_CASES = {
    "gauss-s0.01-b0.1": ("gauss", 0.01, 0.1),
    "gauss-s10-b1e4": ("gauss", 10.0, 1e4),
    "tanh-s10-b0.1": ("tanh", 10.0, 0.1),
    "tanh-s0.01-b1e4": ("tanh", 0.01, 1e4),
    "tanh-s1-b1": ("tanh", 1.0, 1.0),
    "gauss-s0.3-b30": ("gauss", 0.3, 30.0),
}


@pytest.mark.parametrize("case", list(ORACLE_CASES))
def test_blr_update_matches_reference(case, rng):
    kind, sigma, beta = ORACLE_CASES[case]
    phi, y, prior_mean = make_regression(rng, 1000, 256, kind)
    post = update(phi, y, *p32(prior_mean, sigma, beta))
    post_ref = ref.blr_update(phi, y, prior_mean, sigma, beta)
    assert_mean_close(post.mean, post_ref.mean)
    assert_cov_close(covariance(post), post_ref.cov)
    # The eigenbasis the posterior keeps is the reference covariance's, by hand too.
    rebuilt = np.einsum("ij,j,kj->ik", post.eigvecs, post.stddev**2, post.eigvecs)
    assert_cov_close(rebuilt, post_ref.cov)


@pytest.mark.parametrize("layout", ["single", "per_action"])
def test_posterior_covariance_matches_reference(layout, rng):
    """The posterior keeps no covariance; ``posterior_covariance`` rebuilds ``S'`` from
    its eigenbasis. Against the reference's explicit inverse of
    ``I / sigma^2 + beta G`` (float64): within COV_TOL of its largest entry in float32,
    COV64_TOL with the library in float64."""
    assert BLRPosterior._fields == ("mean", "eigvecs", "stddev")
    if layout == "single":
        (phi, y, prior_mean), mask = make_regression(rng, 1000, 256, "tanh"), None
    else:
        phi, y, prior_mean, mask = make_per_action(rng, 2, 1000, 256, "tanh")
    for sigma, beta in [(0.01, 0.1), (10.0, 1e4), (1.0, 3.0)]:
        cov_ref = ref.blr_update(phi, y, prior_mean, sigma, beta, mask=mask).cov
        cov = covariance(update(phi, y, *p32(prior_mean, sigma, beta), mask=mask))
        assert cov.shape == cov_ref.shape and cov.dtype == jnp.float32
        for a in np.ndindex(cov.shape[:-2]):
            assert_cov_close(cov[a], cov_ref[a])
        with jax.enable_x64(True):
            prior = IsotropicPrior(np.float64(prior_mean), sigma)
            post = update(np.float64(phi), np.float64(y), prior, beta, mask=mask)
            cov64 = np.asarray(covariance(post))
        assert cov64.dtype == np.float64
        for a in np.ndindex(cov.shape[:-2]):
            assert_cov_close(cov64[a], cov_ref[a], tol=COV64_TOL)


def test_posterior_covariance_checks_the_posterior(rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 20, 4)
    post = blr_update(phi, y, IsotropicPrior(prior_mean, 1.0), 1.0, mask)
    bad = {
        "eigvecs": post._replace(eigvecs=post.eigvecs[..., :3]),
        "stddev": post._replace(stddev=post.stddev[0]),
    }
    for name, posterior in bad.items():
        with pytest.raises(ValueError, match=f"posterior.{name} must have shape"):
            posterior_covariance(posterior)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("case", list(ORACLE_CASES))
def test_beta_fixed_point_matches_reference(case, rule, rng):
    kind, sigma, beta = ORACLE_CASES[case]
    phi, y, prior_mean = make_regression(rng, 1000, 256, kind)
    with_evidence = case in ("tanh-s1-b1", "gauss-s10-b1e4")
    beta_out, post, history = fixed_point(
        phi, y, *p32(prior_mean, sigma, beta), num_iters=20, rule=rule
    )
    beta_ref, post_ref, history_ref = ref.beta_fixed_point(
        phi,
        y,
        prior_mean,
        sigma,
        beta,
        num_iters=20,
        rule=rule,
        with_evidence=with_evidence,
    )
    assert relative(beta_out, beta_ref) <= BETA_RTOL
    assert_mean_close(post.mean, post_ref.mean)
    assert_cov_close(covariance(post), post_ref.cov)
    assert_history_close(history, history_ref, 1000, evidence_too=with_evidence)


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("seed", [0, 1])
def test_per_action_shared_beta_matches_reference(rule, seed):
    """The paper's sizes: A = 2, N = M = 1000 rows split by action, D = 256, masked."""
    rng = np.random.default_rng(100 + seed)
    phi, y, prior_mean, mask = make_per_action(rng, 2, 1000, 256, "tanh")
    sigma, beta = [(1.0, 1.0), (0.1, 300.0)][seed]
    beta_out, post, history = fixed_point(
        phi, y, *p32(prior_mean, sigma, beta), mask=mask, num_iters=20, rule=rule
    )
    beta_ref, post_ref, history_ref = ref.beta_fixed_point(
        phi,
        y,
        prior_mean,
        sigma,
        beta,
        mask=mask,
        num_iters=20,
        rule=rule,
        with_evidence=rule == "paper",
    )
    assert relative(beta_out, beta_ref) <= BETA_RTOL
    cov = covariance(post)
    assert post.mean.shape == (2, 256) and cov.shape == (2, 256, 256)
    for a in range(2):
        assert_mean_close(post.mean[a], post_ref.mean[a])
        assert_cov_close(cov[a], post_ref.cov[a])
    assert_history_close(history, history_ref, mask.sum(), evidence_too=rule == "paper")


SKEWED_CASES = {  # (sigma, beta)
    "s1-b1": (1.0, 1.0),
    "s0.01-b1e4": (0.01, 1e4),
    "s10-b0.1": (10.0, 0.1),
}


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("case", list(SKEWED_CASES))
def test_per_action_skewed_actions_match_reference(case, rule, rng):
    """A = 4 with a busy action, one with 5 rows (< D), and one with no rows at all."""
    sigma, beta = SKEWED_CASES[case]
    phi, y, prior_mean, mask = make_per_action(
        rng, 4, 300, 16, "gauss", action_probs=[0.7, 0.3, 0.0, 0.0]
    )
    mask[3] = 0
    mask[3, rng.choice(300, 5, replace=False)] = 1
    assert mask[2].sum() == 0 and mask[3].sum() == 5
    beta_out, post, history = fixed_point(
        phi, y, *p32(prior_mean, sigma, beta), mask=mask, num_iters=20, rule=rule
    )
    beta_ref, post_ref, history_ref = ref.beta_fixed_point(
        phi, y, prior_mean, sigma, beta, mask=mask, num_iters=20, rule=rule
    )
    assert relative(beta_out, beta_ref) <= BETA_RTOL
    cov = covariance(post)
    for a in range(4):
        assert_mean_close(post.mean[a], post_ref.mean[a])
        assert_cov_close(cov[a], post_ref.cov[a])
    assert_history_close(history, history_ref, mask.sum())
    # The action without data keeps its prior exactly.
    np.testing.assert_array_equal(post.mean[2], prior_mean[2])
    np.testing.assert_allclose(cov[2], sigma**2 * np.eye(16), rtol=1e-6)


@pytest.mark.parametrize("layout", ["single", "per_action"])
def test_log_evidence_matches_reference(layout, rng):
    if layout == "single":
        phi, y, prior_mean = make_regression(rng, 1000, 256, "tanh")
        mask = (rng.random(1000) > 0.2).astype(np.float32)
    else:
        phi, y, prior_mean, mask = make_per_action(rng, 2, 1000, 256, "tanh")
    for sigma, beta in [(0.01, 0.1), (10.0, 1e4), (1.0, 3.0)]:
        value = evidence(phi, y, *p32(prior_mean, sigma, beta), mask=mask)
        value_ref = ref.log_evidence(phi, y, prior_mean, sigma, beta, mask=mask)
        scale = abs(value_ref) + mask.sum()
        assert abs(float(value) - value_ref) <= EVIDENCE_RTOL * scale, (
            value,
            value_ref,
        )


@pytest.mark.parametrize("layout", ["single", "per_action"])
def test_kl_divergences_match_reference(layout, rng):
    if layout == "single":
        phi, y, prior_mean = make_regression(rng, 1000, 256, "tanh")
        mask = None
    else:
        phi, y, prior_mean, mask = make_per_action(rng, 2, 1000, 256, "tanh")
    for sigma, beta in [(0.01, 0.1), (10.0, 1e4), (1.0, 3.0)]:
        post = update(phi, y, *p32(prior_mean, sigma, beta), mask=mask)
        post_ref = ref.blr_update(phi, y, prior_mean, sigma, beta, mask=mask)
        kl = kl_prior(post, IsotropicPrior(prior_mean, np.float32(sigma)))
        kl_ref = ref.kl_posterior_prior(post_ref, prior_mean, sigma)
        assert kl.shape == kl_ref.shape
        np.testing.assert_array_less(np.abs(kl - kl_ref) / (kl_ref + 1), KL_RTOL)
        # Per-row predictive KL on the first 100 rows of each regression.
        rows = phi[..., :100, :]
        kl_q = kl_rows(rows, post, *p32(prior_mean, sigma, beta))
        kl_q_ref = ref.kl_predictive(rows, post_ref, prior_mean, sigma, beta)
        assert kl_q.shape == kl_q_ref.shape == rows.shape[:-1]
        np.testing.assert_array_less(np.abs(kl_q - kl_q_ref) / (kl_q_ref + 1), KL_RTOL)


def test_x64_policy_float64_in_float64_out(rng):
    """With x64 enabled and float64 inputs the whole solve runs in float64."""
    phi, y, prior_mean = make_regression(rng, 300, 32, "network")
    phi, y, prior_mean = (np.float64(a) for a in (phi, y, prior_mean))
    with jax.enable_x64(True):
        prior = IsotropicPrior(prior_mean, 1.0)
        beta_out, post, history = fixed_point(phi, y, prior, 1.0, num_iters=20)
        value = evidence(phi, y, prior, 1.0)
        cov = covariance(post)
    for array in (beta_out, post.mean, cov, history.log_evidence, value):
        assert array.dtype == jnp.float64
    beta_ref, post_ref, history_ref = ref.beta_fixed_point(phi, y, prior_mean, 1.0, 1.0)
    np.testing.assert_allclose(beta_out, beta_ref, rtol=1e-9)
    assert_mean_close(post.mean, post_ref.mean, rtol=1e-8)
    np.testing.assert_allclose(
        history.log_evidence, history_ref.log_evidence, rtol=1e-9
    )
    # float32 inputs stay float32, even with x64 on.
    with jax.enable_x64(True):
        post32 = update(*f32(phi, y), IsotropicPrior(np.float32(prior_mean), 1.0), 1.0)
    assert post32.mean.dtype == jnp.float32


def test_float32_accuracy_on_ill_conditioned_network_features(rng):
    """CartPole-like tanh features, cond(G) ~ 1e7: the limit of Gram + eigh in float32.

    eigh's absolute error, a few eps * max(lam), makes the smallest eigenvalues (and so
    the mean along them) inaccurate; beta and the fit stay within 1%, the training MSE
    within 3%. The weights themselves are not identified to float32 precision here, so
    they are not compared.
    """
    phi, y, prior_mean = make_regression(rng, 1000, 256, "network")
    for sigma, beta in [(1.0, 1.0), (10.0, 1e4)]:
        beta_out, post, history = fixed_point(phi, y, *p32(prior_mean, sigma, beta))
        beta_ref, post_ref, history_ref = ref.beta_fixed_point(
            phi, y, prior_mean, sigma, beta, with_evidence=False
        )
        assert relative(beta_out, beta_ref) <= 1e-2
        assert relative(history.mse[-1], history_ref.mse[-1]) <= 3e-2
        fit = phi.astype(np.float64) @ np.asarray(post.mean, np.float64)
        fit_ref = phi.astype(np.float64) @ post_ref.mean
        assert np.linalg.norm(fit - fit_ref) / np.linalg.norm(fit_ref) <= 1e-2


# ------------------------------------------------------------------------- properties


def _with_junk_rows(rng, phi, y, num_junk):
    """Appends masked-out rows holding NaN, inf and huge features and NaN targets."""
    junk = rng.normal(size=(num_junk, phi.shape[1])).astype(np.float32) * 1e30
    junk[0, 0], junk[1, :], junk[2, 1] = np.nan, np.inf, -np.inf
    junk_y = np.full(num_junk, np.nan, np.float32)
    mask = np.r_[np.ones(len(y)), np.zeros(num_junk)].astype(np.float32)
    order = rng.permutation(len(y) + num_junk)
    return (
        np.concatenate([phi, junk])[order],
        np.concatenate([y, junk_y])[order],
        mask[order],
    )


def _float64_fixed_point(phi, y, prior_mean, mask=None, **kwargs):
    """``fixed_point`` in float64 (under x64) at the float32 tests' sigma and beta."""
    cast = lambda a: None if a is None else np.float64(a)  # noqa: E731
    with jax.enable_x64(True):
        prior = IsotropicPrior(cast(prior_mean), 0.5)
        out = fixed_point(cast(phi), cast(y), prior, 2.0, mask=cast(mask), **kwargs)
        return jax.tree.map(np.asarray, out)


def _assert_float32_matches_reference(out, phi, y, prior_mean, mask=None, rule="paper"):
    """A float32 ``fixed_point`` output matches the float64 reference.

    It is checked at the oracle tolerances.
    """
    beta_out, post, history = out
    for leaf in jax.tree.leaves(out):
        assert np.all(np.isfinite(leaf))
    beta_ref, post_ref, history_ref = ref.beta_fixed_point(
        phi, y, prior_mean, 0.5, 2.0, mask=mask, rule=rule
    )
    assert relative(beta_out, beta_ref) <= BETA_RTOL
    means = np.reshape(post.mean, (-1, 8))
    covs = np.reshape(covariance(post), (-1, 8, 8))
    for a in range(len(means)):
        assert_mean_close(means[a], np.reshape(post_ref.mean, (-1, 8))[a])
        assert_cov_close(covs[a], np.reshape(post_ref.cov, (-1, 8, 8))[a])
    num_rows = len(y) if mask is None else mask.sum()
    assert_history_close(history, history_ref, num_rows)


# Masking and permuting rows are exact identities, so they are checked in float64,
# where rounding leaves them at about 1e-14. In float32 the Gram matrix is summed in
# another order once the rows move, and XLA:CPU picks the order by the CPU's features:
# on an AMD EPYC the masked posterior moved by 3.5e-6 absolute (2.2e-4 relative at an
# entry near zero) where an Intel Xeon gave under 2e-5. So in float32 each side is held
# to the float64 reference at the oracle tolerances instead, junk rows and all.
IDENTITY_RTOL, IDENTITY_ATOL = 1e-10, 1e-12


@pytest.mark.parametrize("rule", RULES)
def test_masked_row_is_a_dropped_row(rule, rng):
    phi, y, prior_mean = make_regression(rng, 60, 8)
    phi_junk, y_junk, mask = _with_junk_rows(rng, phi, y, 12)
    out = _float64_fixed_point(phi, y, prior_mean, rule=rule)
    out_masked = _float64_fixed_point(phi_junk, y_junk, prior_mean, mask, rule=rule)
    for leaf, leaf_masked in zip(
        jax.tree.leaves(out), jax.tree.leaves(out_masked), strict=True
    ):
        assert leaf_masked.dtype == np.float64 and np.all(np.isfinite(leaf_masked))
        np.testing.assert_allclose(
            leaf_masked, leaf, rtol=IDENTITY_RTOL, atol=IDENTITY_ATOL
        )
    args = p32(prior_mean, 0.5, 2.0)
    out32 = fixed_point(phi_junk, y_junk, *args, rule=rule, mask=mask)
    _assert_float32_matches_reference(out32, phi, y, prior_mean, rule=rule)
    with jax.enable_x64(True):
        prior64 = IsotropicPrior(np.float64(prior_mean), 0.5)
        ev_masked, ev = (
            float(evidence(np.float64(p), np.float64(t), prior64, 2.0, mask=m))
            for p, t, m in ((phi_junk, y_junk, np.float64(mask)), (phi, y, None))
        )
    np.testing.assert_allclose(ev_masked, ev, rtol=IDENTITY_RTOL)
    err = abs(float(evidence(phi_junk, y_junk, *args, mask=mask)) - ev)
    assert err <= EVIDENCE_RTOL * (abs(ev) + len(y))
    # A 0/1 float mask and a bool mask are the same thing.
    post_bool = update(phi_junk, y_junk, *args, mask=mask > 0)
    post_float = update(phi_junk, y_junk, *args, mask=mask)
    np.testing.assert_array_equal(post_bool.mean, post_float.mean)


def test_permuting_rows_changes_nothing(rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 60, 8)
    order = rng.permutation(60)
    permuted = (phi[:, order], y[:, order], prior_mean, mask[:, order])
    out = _float64_fixed_point(phi, y, prior_mean, mask)
    out_perm = _float64_fixed_point(*permuted)
    for leaf, leaf_perm in zip(
        jax.tree.leaves(out), jax.tree.leaves(out_perm), strict=True
    ):
        np.testing.assert_allclose(
            leaf_perm, leaf, rtol=IDENTITY_RTOL, atol=IDENTITY_ATOL
        )
    out32 = fixed_point(*permuted[:2], *p32(prior_mean, 0.5, 2.0), mask=permuted[3])
    _assert_float32_matches_reference(out32, phi, y, prior_mean, mask)


def test_covariance_is_symmetric_positive_definite(rng):
    phi, y, prior_mean = make_regression(rng, 1000, 256, "tanh")
    post = update(phi, y, *p32(prior_mean, 1.0, 1.0))
    cov = np.asarray(covariance(post), np.float64)
    np.testing.assert_allclose(cov, cov.T, atol=1e-6 * np.abs(cov).max())
    np.linalg.cholesky(cov)  # raises unless positive definite
    eigvecs = np.asarray(post.eigvecs, np.float64)
    np.testing.assert_allclose(eigvecs.T @ eigvecs, np.eye(256), atol=1e-5)
    assert np.all(post.stddev > 0) and np.all(post.stddev <= 1.0 + 1e-6)


def test_thompson_draws_have_the_posterior_mean_and_cov(rng):
    phi, y, prior_mean = make_regression(rng, 30, 4)
    post = update(phi, y, *p32(prior_mean, 1.0, 0.5))
    num_draws = 40_000
    w = np.asarray(draws(jax.random.split(jax.random.key(0), num_draws), post), float)
    mean, cov = ref.blr_update(phi, y, prior_mean, 1.0, 0.5)  # the float64 posterior
    # Whitened draws should be N(0, I): mean within 5 standard errors, cov within 0.05.
    white = np.linalg.solve(np.linalg.cholesky(cov), (w - mean).T).T
    assert np.all(np.abs(white.mean(0)) < 5 / np.sqrt(num_draws))
    np.testing.assert_allclose(np.cov(white.T), np.eye(4), atol=0.05)


def test_thompson_sample_is_deterministic_in_its_key(rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 60, 8)
    post = update(phi, y, *p32(prior_mean, 1.0, 1.0), mask=mask)
    sample = jax.jit(thompson_sample)
    a = sample(jax.random.key(3), post)
    b = sample(jax.random.key(3), post)
    c = sample(jax.random.key(4), post)
    assert a.shape == (2, 8) and a.dtype == jnp.float32
    np.testing.assert_array_equal(a, b)
    assert np.all(a != c)


def test_sequential_updates_equal_one_batch_update(rng):
    """Sequential Bayes through the isotropic-prior API, where it is exact.

    A first batch with orthogonal features ``Phi_1^T Phi_1 = c I`` leaves an isotropic
    posterior ``N(m_1, s_1^2 I)``, ``s_1^2 = 1 / (1 / sigma^2 + beta c)``. Updating that
    prior with a second batch must give the batch posterior of both, and the evidence
    must factor: ``log p(y_1, y_2) = log p(y_1) + log p(y_2 | y_1)``.
    """
    dim, sigma, beta, scale = 8, 0.7, 3.0, 2.5
    q, _ = np.linalg.qr(rng.normal(size=(dim, dim)))
    phi1 = np.float32(np.sqrt(scale) * q.T)
    y1 = np.float32(rng.normal(size=dim))
    phi2, y2, prior_mean = make_regression(rng, 40, dim)
    first = update(phi1, y1, *p32(prior_mean, sigma, beta))
    sigma1 = (1 / sigma**2 + beta * scale) ** -0.5
    np.testing.assert_allclose(covariance(first), sigma1**2 * np.eye(dim), atol=1e-6)
    second = update(phi2, y2, *p32(first.mean, sigma1, beta))
    both = update(np.r_[phi1, phi2], np.r_[y1, y2], *p32(prior_mean, sigma, beta))
    np.testing.assert_allclose(second.mean, both.mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(
        covariance(second), covariance(both), rtol=1e-5, atol=1e-7
    )
    chained = evidence(phi1, y1, *p32(prior_mean, sigma, beta)) + evidence(
        phi2, y2, *p32(first.mean, sigma1, beta)
    )
    joint = evidence(np.r_[phi1, phi2], np.r_[y1, y2], *p32(prior_mean, sigma, beta))
    np.testing.assert_allclose(chained, joint, rtol=1e-5)


# Problems where the evidence is hard to climb: (kind, M, D, sigma, beta0, prior scale).
CLIMB_CASES = {
    "wide-prior-far-start": ("gauss", 200, 16, 10.0, 1e4, 1.0),
    "narrow-prior": ("tanh", 200, 16, 0.01, 0.1, 1.0),
    "far-prior-mean": ("gauss", 200, 16, 0.05, 1.0, 30.0),
    "fewer-rows-than-features": ("tanh", 10, 16, 1.0, 1.0, 1.0),
    "network-features": ("network", 200, 16, 1.0, 1e3, 1.0),
}


def _climb_problem(rng, case):
    kind, num_rows, dim, sigma, beta, prior_scale = CLIMB_CASES[case]
    phi, y, prior_mean = make_regression(rng, num_rows, dim, kind)
    prior_mean = prior_scale * prior_mean
    return phi, y, prior_mean, sigma, beta


def _float64_climb(phi, y, prior_mean, sigma, beta, **hyperprior):
    """30 iterations of eq (16) in float64 (under x64): the history."""
    with jax.enable_x64(True):
        _, _, history = fixed_point(
            *map(np.float64, (phi, y)),
            IsotropicPrior(np.float64(prior_mean), sigma),
            beta,
            num_iters=30,
            **hyperprior,
        )
    return history


@pytest.mark.parametrize("case", list(CLIMB_CASES))
def test_evidence_never_drops_over_the_iterations(case, rng):
    """eq (16) is a half-damped EM step in 1/beta, so it climbs the evidence."""
    phi, y, prior_mean, sigma, beta = _climb_problem(rng, case)
    history = _float64_climb(phi, y, prior_mean, sigma, beta)
    steps = np.diff(np.asarray(history.log_evidence))
    assert np.all(steps >= -1e-9 * np.abs(history.log_evidence[:-1])), steps.min()
    # float32, with a tolerance of float32 rounding of the evidence.
    _, _, history32 = fixed_point(phi, y, *p32(prior_mean, sigma, beta), num_iters=30)
    ev32 = np.asarray(history32.log_evidence, np.float64)
    assert np.all(np.diff(ev32) >= -1e-5 * (np.abs(ev32[:-1]) + len(y)))


@pytest.mark.parametrize(
    "case", [c for c in CLIMB_CASES if c != "fewer-rows-than-features"]
)
def test_beta_satisfies_its_own_fixed_point(case, rng):
    """After enough iterations both rules return ``beta (T + R) = M``, the same beta."""
    phi, y, prior_mean, sigma, beta = _climb_problem(rng, case)
    betas = {}
    for rule, num_iters in (("paper", 400), ("mackay", 100)):
        beta_out, _, history = fixed_point(
            phi, y, *p32(prior_mean, sigma, beta), num_iters=num_iters, rule=rule
        )
        num_rows = len(y)
        balance = beta_out * (history.trace[-1] + history.mse[-1] * num_rows) / num_rows
        assert abs(float(balance) - 1) <= 1e-4, (rule, float(balance))
        betas[rule] = float(beta_out)
    assert relative(betas["paper"], betas["mackay"]) <= 1e-4, betas


def _evidence_maximum(
    phi, y, prior_mean, sigma, mask=None, bracket=(-8.0, 12.0), nu=0.0, s0=1.0
):
    """argmax over beta of the reference log evidence, plus the log Gamma hyperprior
    when ``nu > 0``, found by scipy over log(beta)."""

    def objective(log_beta):
        beta = np.exp(log_beta)
        value = ref.log_evidence(phi, y, prior_mean, sigma, beta, mask=mask)
        return -(value + (_log_beta_prior(beta, nu, s0) if nu > 0 else 0.0))

    result = scipy.optimize.minimize_scalar(
        objective, bounds=bracket, method="bounded", options={"xatol": 1e-6}
    )
    return float(np.exp(result.x))


def _log_beta_prior(beta, nu, s0):
    """log Gamma(beta; nu / 2, rate nu s0^2 / 2), up to a constant."""
    return (nu / 2 - 1) * np.log(beta) - nu * s0**2 * beta / 2


def _converged(phi, y, prior_mean, sigma, mask=None, **hyperprior):
    """``(rule, beta, history)`` of both rules after enough iterations to converge."""
    for rule, num_iters in (("paper", 400), ("mackay", 100)):
        beta_out, _, history = fixed_point(
            phi,
            y,
            *p32(prior_mean, sigma, 1.0),
            mask=mask,
            num_iters=num_iters,
            rule=rule,
            **hyperprior,
        )
        yield rule, beta_out, history


def _oracle_problem(rng, layout):
    if layout == "single":
        return (*make_regression(rng, 200, 16, "tanh"), None)
    return make_per_action(rng, 3, 200, 16, "tanh")


@pytest.mark.parametrize("layout", ["single", "per_action"])
def test_fixed_point_is_the_evidence_maximum(layout, rng):
    phi, y, prior_mean, mask = _oracle_problem(rng, layout)
    best = _evidence_maximum(phi, y, prior_mean, 0.5, mask=mask)
    for rule, beta_out, _ in _converged(phi, y, prior_mean, 0.5, mask):
        assert relative(beta_out, best) <= 1e-3, (rule, float(beta_out), best)


# (nu, s0): a weak, a middling and a strong hyperprior on the noise precision.
HYPERPRIORS = [(10.0, 1.0), (100.0, 0.3), (1000.0, 3.0)]


@pytest.mark.parametrize("nu, s0", HYPERPRIORS)
@pytest.mark.parametrize("layout", ["single", "per_action"])
def test_hyperprior_fixed_point_maximises_evidence_plus_log_prior(layout, nu, s0, rng):
    """Both rules reach the argmax of log p(y | beta) + log Gamma(beta; nu/2, nu s0^2/2)
    (scipy on the float64 reference), where beta (T + R + nu s0^2) = M + nu - 2."""
    phi, y, prior_mean, mask = _oracle_problem(rng, layout)
    best = _evidence_maximum(phi, y, prior_mean, 0.5, mask=mask, nu=nu, s0=s0)
    num_rows = len(y) if mask is None else mask.sum()
    hyperprior = dict(beta_prior=BetaPrior(np.float32(nu), np.float32(s0)))
    for rule, beta_out, history in _converged(
        phi, y, prior_mean, 0.5, mask, **hyperprior
    ):
        assert relative(beta_out, best) <= 1e-3, (rule, float(beta_out), best)
        spread = history.trace[-1] + history.mse[-1] * num_rows + nu * s0**2
        balance = float(beta_out * spread / (num_rows + nu - 2))
        assert abs(balance - 1) <= 1e-4, (rule, balance)


def test_hyperprior_bounds_beta_where_the_data_fit_exactly(rng):
    """Targets the prior mean already fits: without a hyperprior beta runs to beta_max
    (the collapse of the posterior); with one it stays under (M + nu - 2) / (nu s0^2).
    """
    phi, _, prior_mean = make_regression(rng, 200, 16, "tanh")
    y = (phi.astype(np.float64) @ prior_mean).astype(np.float32)
    args = p32(prior_mean, 1.0, 1.0)
    beta_free, _, _ = fixed_point(phi, y, *args, num_iters=100)
    assert float(beta_free) == BETA_MAX
    nu, s0 = 100.0, 0.1
    bound = (200 + nu - 2) / (nu * s0**2)
    for rule in RULES:
        beta_out, _, _ = fixed_point(
            phi, y, *args, num_iters=400, rule=rule, beta_prior=BetaPrior(nu, s0)
        )
        # T = sum sigma^2 lam / (1 + x) is about D / beta once x >> 1: beta nu s0^2
        # is then M + nu - 2 - D, just under the bound.
        assert 0.9 * bound <= float(beta_out) <= bound, (rule, float(beta_out), bound)


@pytest.mark.parametrize("case", list(CLIMB_CASES))
def test_hyperprior_evidence_plus_log_prior_never_drops(case, rng):
    """With the hyperprior eq (16) is still a half-damped EM step: it climbs the log
    posterior of beta."""
    phi, y, prior_mean, sigma, beta = _climb_problem(rng, case)
    nu, s0 = 50.0, 0.5
    history = _float64_climb(
        phi, y, prior_mean, sigma, beta, beta_prior=BetaPrior(nu, s0)
    )
    objective = np.asarray(history.log_evidence) + _log_beta_prior(
        np.asarray(history.beta), nu, s0
    )
    steps = np.diff(objective)
    assert np.all(steps >= -1e-9 * np.abs(objective[:-1])), steps.min()


def test_no_hyperprior_is_bit_for_bit_the_plain_update(rng):
    """nu = 0, traced or not, changes no bit.

    The pseudo-rows and sums are exact zeros.
    """
    phi, y, prior_mean, mask = make_per_action(rng, 2, 200, 16, "tanh")
    for rule in RULES:
        plain = fixed_point(phi, y, *p32(prior_mean, 0.5, 2.0), mask=mask, rule=rule)
        traced = fixed_point(
            phi,
            y,
            *p32(prior_mean, 0.5, 2.0),
            mask=mask,
            rule=rule,
            beta_prior=BetaPrior(np.float32(0.0), np.float32(7.0)),
        )
        for a, b in zip(jax.tree.leaves(plain), jax.tree.leaves(traced), strict=True):
            assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    # Plain values are checked (traced ones are not read, as for sigma and beta).
    prior = IsotropicPrior(prior_mean, 0.5)
    with pytest.raises(ValueError, match="beta_prior.nu must be >= 0, got -1.0"):
        beta_fixed_point(phi, y, prior, 2.0, beta_prior=BetaPrior(nu=-1.0))
    with pytest.raises(ValueError, match="beta_prior.s0 must be a positive number"):
        beta_fixed_point(phi, y, prior, 2.0, beta_prior=BetaPrior(s0=0.0))


def test_fixed_point_is_the_evidence_maximum_on_a_bimodal_evidence():
    """Small sigma, prior mean far from the data: the evidence has two maxima in beta.

    The paper's concavity claim fails here (docs/deviations.md, item 3). eq (16) still
    climbs from every start, and stops at the local maximum on its side of the valley.
    """
    rng = np.random.default_rng(0)
    num_rows, dim, sigma = 50, 2, 0.05
    phi = rng.normal(size=(num_rows, dim))
    weights = rng.normal(size=dim)
    y = phi @ weights + 0.03 * rng.normal(size=num_rows)
    prior_mean = weights + np.sign(rng.normal(size=dim))
    grid = np.geomspace(1e-3, 1e6, 300)
    curve = np.array([ref.log_evidence(phi, y, prior_mean, sigma, b) for b in grid])
    peaks = np.flatnonzero((curve[1:-1] > curve[:-2]) & (curve[1:-1] > curve[2:])) + 1
    assert len(peaks) == 2, "the problem should have two evidence maxima"
    valley = grid[peaks[0] + np.argmin(curve[peaks[0] : peaks[1]])]
    low = _evidence_maximum(phi, y, prior_mean, sigma, bracket=(-8, np.log(valley)))
    high = _evidence_maximum(phi, y, prior_mean, sigma, bracket=(np.log(valley), 14))
    assert low < valley < high
    starts = {1e-3: low, valley / 3: low, valley * 3: high, 1e6: high}
    with jax.enable_x64(True):
        for start, target in starts.items():
            beta_out, _, history = fixed_point(
                phi, y, IsotropicPrior(prior_mean, sigma), start, num_iters=400
            )
            ev = np.asarray(history.log_evidence)
            assert np.all(np.diff(ev) >= -1e-9 * np.abs(ev[:-1])), start
            assert relative(beta_out, target) <= 1e-4, (start, float(beta_out), target)


def test_posterior_residual_never_exceeds_the_prior_means(rng):
    """R(m') <= R(m_p) at every iterate, on rank-deficient and degenerate problems.

    A posterior that moved along a direction the data never saw (a bug of an early
    version) fit ``y = 1`` worse than ``m = 0``.
    """
    dim = 32
    base = rng.normal(size=(200, 8))
    features = {
        "duplicated-columns": base[:, rng.integers(0, 8, size=dim)],
        "fewer-rows": rng.normal(size=(10, dim)),
        "saturated": np.sign(rng.normal(size=(200, dim))),
        "network": make_features(rng, 200, dim, "network"),
        "scaled-columns": rng.normal(size=(20, dim)) * np.geomspace(1e-3, 1e3, dim),
    }
    for name, phi in features.items():
        phi = np.float32(phi)
        for target in ("ones", "noise"):
            y = np.ones(len(phi)) if target == "ones" else rng.normal(size=len(phi))
            for sigma, beta in [(10.0, 1e4), (1e3, 1e8), (1.0, 1.0)]:
                # Pad to one shape so that a single compiled function serves all cases.
                pad = 200 - len(phi)
                mask = np.r_[np.ones(len(phi)), np.zeros(pad)]
                args = (
                    np.pad(phi, ((0, pad), (0, 0))),
                    np.float32(np.pad(y, (0, pad))),
                )
                _, post, history = fixed_point(
                    *args, *p32(np.zeros(dim, np.float32), sigma, beta), mask=mask
                )
                label = (name, target, sigma, beta)
                prior_mse = float(history.prior_mse)
                assert np.all(history.mse <= prior_mse * (1 + 1e-5)), label
                fit = phi.astype(np.float64) @ np.asarray(post.mean, np.float64)
                assert np.sum((y - fit) ** 2) <= np.sum(y**2) * (1 + 1e-5), label
                assert np.all(np.isfinite(post.mean)), label


def test_posterior_is_at_the_returned_beta(rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 60, 8)
    for rule in RULES:
        beta_out, post, history = fixed_point(
            phi, y, *p32(prior_mean, 0.5, 10.0), mask=mask, rule=rule
        )
        assert history.beta[-1] == beta_out
        at_beta = update(
            phi, y, IsotropicPrior(prior_mean, np.float32(0.5)), beta_out, mask=mask
        )
        for leaf, leaf_at in zip(
            jax.tree.leaves(post), jax.tree.leaves(at_beta), strict=True
        ):
            np.testing.assert_allclose(leaf, leaf_at, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(
            history.log_evidence[-1],
            evidence(
                phi, y, IsotropicPrior(prior_mean, np.float32(0.5)), beta_out, mask=mask
            ),
            rtol=1e-6,
        )


@pytest.mark.parametrize("num_iters", [0, 1, 7])
def test_history_shapes_and_start(num_iters, rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 60, 8)
    beta0 = np.float32(3.0)
    beta_out, post, history = fixed_point(
        phi,
        y,
        IsotropicPrior(prior_mean, np.float32(0.5)),
        beta0,
        mask=mask,
        num_iters=num_iters,
    )
    for field in ("beta", "mse", "trace", "log_evidence"):
        assert getattr(history, field).shape == (num_iters + 1,), field
    assert history.prior_mse.shape == ()
    assert history.beta[0] == beta0
    if num_iters == 0:
        assert beta_out == beta0
        at_beta = update(
            phi, y, IsotropicPrior(prior_mean, np.float32(0.5)), beta0, mask=mask
        )
        np.testing.assert_allclose(post.mean, at_beta.mean, rtol=1e-6)


def test_initial_beta_is_clipped_to_the_bounds(rng):
    phi, y, prior_mean = make_regression(rng, 60, 8)
    _, _, history = fixed_point(
        phi,
        y,
        IsotropicPrior(prior_mean, np.float32(0.5)),
        np.float32(1e12),
        num_iters=3,
    )
    assert history.beta[0] == np.float32(BETA_MAX)
    beta_out, _, history = fixed_point(
        phi,
        y,
        *p32(prior_mean, 0.5, 1.0),
        num_iters=3,
        beta_prior=BetaPrior(beta_min=5.0, beta_max=5.0),
    )
    assert beta_out == 5.0 and np.all(history.beta == 5.0)
    assert BETA_MIN < BETA_MAX


def test_interpolating_regression_is_a_neutral_fixed_point_of_eq16(rng):
    """M <= rank and an exact fit: eq (16) returns beta_new ~= beta, MacKay moves on.

    With ``x_i = sigma^2 beta lam_i >> 1`` on all ``M`` seen directions, eq (16) gives
    ``beta_new = beta + O(1 / (sigma^2 lam))``: beta crawls (here by about 2e-4 per
    iteration). The evidence keeps rising with beta, and MacKay's rule multiplies beta
    by a large factor each step, until ``R`` is at the rounding floor of the residual;
    from there its beta wanders (in float32 somewhere in 1e2-1e5, set by the CPU's
    kernels), never back down to the start. Both are what the float64 reference does
    too, for eq (16) exactly.
    """
    num_rows, dim = 20, 50
    phi = rng.normal(size=(num_rows, dim)).astype(np.float32)
    y = (phi @ rng.normal(size=dim)).astype(np.float32)
    prior_mean = np.zeros(dim, np.float32)
    for beta in (1.0, 100.0):
        paper, _, history = fixed_point(phi, y, *p32(prior_mean, 10.0, beta))
        paper_ref, _, _ = ref.beta_fixed_point(
            phi, y, prior_mean, 10.0, beta, with_evidence=False
        )
        assert relative(paper, beta) < 1e-2
        assert relative(paper, paper_ref) < 1e-5
        assert np.all(np.diff(history.beta) > 0)  # crawling up, not standing still
        mackay, _, history = fixed_point(
            phi, y, *p32(prior_mean, 10.0, beta), rule="mackay"
        )
        # The first step jumps; the level it then wanders at is set by the rounding
        # floor of R, so by the CPU's kernels and the compile mode (seen: 660-21,000
        # from beta = 100): only "never back down to the start" is held to.
        assert history.beta[1] > 10 * beta and np.all(history.beta[1:] > 3 * beta)
        assert mackay > 3 * paper
        assert history.mse[-1] < 1e-6 * history.prior_mse
    # The evidence really does increase with beta here, towards beta_max.
    curve = [ref.log_evidence(phi, y, prior_mean, 10.0, b) for b in (1.0, 1e2, 1e4)]
    assert curve[0] < curve[1] < curve[2]


# ------------------------------------------------------------------------- stress


def _everything(phi, y, prior_mean, mask, sigma, beta, key):
    """Every output of the API for one problem, for the NaN/inf stress grid."""
    out, prior = {}, IsotropicPrior(prior_mean, sigma)
    for rule in RULES:
        beta_out, post, history = beta_fixed_point(
            phi, y, prior, beta, mask=mask, num_iters=20, rule=rule
        )
        out[rule] = dict(
            beta=beta_out,
            posterior=post,
            covariance=posterior_covariance(post),
            history=history,
            kl_prior=kl_posterior_prior(post, prior),
            kl_rows=kl_predictive(phi, post, prior, beta_out),
            sample=thompson_sample(key, post),
            evidence=log_evidence(phi, y, prior, beta_out, mask=mask),
        )
    return out


everything = jax.jit(jax.vmap(_everything))

STRESS_SIGMA_BETA = [(1e-3, 1e-3), (1e-3, 1e8), (1e3, 1e-3), (1e3, 1e8), (1.0, 1.0)]


def _stress_batch(rng, dim, num_rows, feature_kinds, mask_kinds):
    """A stack of A = 2 problems over features x masks x (sigma, beta)."""
    problems = []
    for feature_kind in feature_kinds:
        for mask_kind in mask_kinds:
            for sigma, beta in STRESS_SIGMA_BETA:
                if feature_kind == "gauss":
                    phi = rng.normal(size=(2, num_rows, dim))
                elif feature_kind == "saturated":  # tanh at +-1
                    phi = np.tanh(1e3 * rng.normal(size=(2, num_rows, dim)))
                else:  # half the rows all zero
                    phi = rng.normal(size=(2, num_rows, dim))
                    phi[:, ::2] = 0
                y = 10 * rng.normal(size=(2, num_rows))
                actions = rng.integers(0, 2, size=num_rows)
                mask = actions[None] == np.arange(2)[:, None]
                if mask_kind == "one-action-empty":
                    mask[1] = False
                elif mask_kind == "all-masked":
                    mask[:] = False
                elif mask_kind == "few-rows":  # M < D for every D >= 4
                    mask[:, 3:] = False
                problems.append((phi, y, rng.normal(size=(2, dim)), mask, sigma, beta))
    columns = [np.float32(np.stack(c)) for c in zip(*problems, strict=True)]
    keys = jax.random.split(jax.random.key(0), len(problems))
    return columns, keys


STRESS_GRID = {  # D: (N, feature kinds, mask kinds)
    2: (
        64,
        ["gauss", "saturated", "zero-rows"],
        ["random", "one-action-empty", "all-masked"],
    ),
    32: (64, ["gauss", "saturated", "zero-rows"], ["random", "few-rows", "all-masked"]),
    512: (128, ["saturated", "zero-rows"], ["random", "one-action-empty"]),
}


@pytest.mark.parametrize("dim", list(STRESS_GRID))
def test_no_nan_or_inf_anywhere(dim, rng):
    num_rows, feature_kinds, mask_kinds = STRESS_GRID[dim]
    columns, keys = _stress_batch(rng, dim, num_rows, feature_kinds, mask_kinds)
    out = everything(*columns, keys)
    for path, leaf in jax.tree_util.tree_leaves_with_path(out):
        bad = ~np.isfinite(np.asarray(leaf)).reshape(len(keys), -1).all(axis=1)
        assert not bad.any(), (jax.tree_util.keystr(path), np.flatnonzero(bad))
    for rule in RULES:
        beta_out = out[rule]["beta"]
        assert np.all((beta_out >= BETA_MIN) & (beta_out <= BETA_MAX))
        assert np.all(out[rule]["kl_prior"] >= -1e-3)
    # Fully masked problems keep beta and the prior exactly.
    mask = columns[3]
    empty = ~mask.any(axis=(1, 2))
    for rule in RULES:
        np.testing.assert_array_equal(out[rule]["beta"][empty], columns[5][empty])
        np.testing.assert_array_equal(
            out[rule]["posterior"].mean[empty], columns[2][empty]
        )


# ------------------------------------------------------------------------- transforms


def test_jit_equals_no_jit(rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 60, 8)
    args = (phi, y, IsotropicPrior(prior_mean, np.float32(0.5)), np.float32(2.0))
    eager = beta_fixed_point(*args, mask=mask, num_iters=20)
    jitted = fixed_point(*args, mask=mask, num_iters=20)
    for leaf, leaf_jit in zip(
        jax.tree.leaves(eager), jax.tree.leaves(jitted), strict=True
    ):
        leaf = np.asarray(leaf)
        np.testing.assert_allclose(leaf_jit, leaf, atol=1e-5 * np.abs(leaf).max())


def test_vmap_over_seeds_equals_a_loop(rng):
    problems = [make_per_action(np.random.default_rng(s), 2, 60, 8) for s in range(5)]
    stacked = [np.stack(c) for c in zip(*problems, strict=True)]
    sigma, beta = np.float32(0.5), np.float32([0.1, 1.0, 10.0, 100.0, 1e3])
    # The prior is a pytree: vmapped with the data, a scale per seed.
    prior = IsotropicPrior(stacked[2], np.full(5, sigma))

    def one(phi, y, prior, mask, beta):
        return beta_fixed_point(phi, y, prior, beta, mask=mask, num_iters=20)

    batched = jax.jit(jax.vmap(one))(stacked[0], stacked[1], prior, stacked[3], beta)
    for s, (phi, y, prior_mean, mask) in enumerate(problems):
        single = fixed_point(
            phi, y, IsotropicPrior(prior_mean, sigma), beta[s], mask=mask, num_iters=20
        )
        for leaf, leaf_s in zip(
            jax.tree.leaves(batched), jax.tree.leaves(single), strict=True
        ):
            np.testing.assert_allclose(leaf[s], leaf_s, rtol=1e-5, atol=1e-7)


def test_new_hyperparameter_values_do_not_recompile(rng):
    phi, y, prior_mean = make_regression(rng, 60, 8)
    fresh = jax.jit(functools.partial(beta_fixed_point, num_iters=5))
    for sigma, beta in [(0.5, 1.0), (3.0, 1e4), (0.01, 1e-2)]:
        fresh(phi, y, *p32(prior_mean, sigma, beta))
    assert fresh._cache_size() == 1


# ------------------------------------------------------------------------- errors


def _valid_args(rng):
    phi, y, prior_mean, mask = make_per_action(rng, 2, 20, 4)
    return dict(phi=phi, y=y, prior_mean=prior_mean, sigma=1.0, beta=1.0, mask=mask)


def _with_prior(kwargs):
    """``kwargs`` with ``prior_mean`` and ``sigma`` made into one IsotropicPrior."""
    kwargs = dict(kwargs)
    kwargs["prior"] = IsotropicPrior(kwargs.pop("prior_mean"), kwargs.pop("sigma"))
    return kwargs


def _assert_one_line(info):
    assert "\n" not in str(info.value), str(info.value)


BAD_ARGUMENTS = {
    "phi-rank": (dict(phi=np.zeros(20)), "phi must be"),
    "phi-rank-4": (dict(phi=np.zeros((1, 2, 20, 4))), "phi must be"),
    "y-shape": (dict(y=np.zeros((2, 19))), "y must have shape"),
    "y-single-for-per-action": (dict(y=np.zeros(20)), "y must have shape"),
    "prior-mean-shape": (
        dict(prior_mean=np.zeros((2, 5))),
        "prior.mean must have shape",
    ),
    "prior-mean-unbatched": (
        dict(prior_mean=np.zeros(4)),
        "prior.mean must have shape",
    ),
    "mask-shape": (dict(mask=np.ones(20)), "mask must have shape"),
    "sigma-zero": (dict(sigma=0.0), "prior.scale must be a positive number"),
    "sigma-negative": (dict(sigma=-1.0), "prior.scale must be a positive number"),
    "sigma-nan": (dict(sigma=float("nan")), "prior.scale must be a positive number"),
    "sigma-vector": (dict(sigma=np.ones(2)), "prior.scale must be a scalar"),
    "beta-zero": (dict(beta=0), "beta must be a positive number"),
    "beta-negative": (dict(beta=-3.0), "beta must be a positive number"),
    "beta-numpy-scalar": (dict(beta=np.float32(-1)), "beta must be a positive number"),
}


@pytest.mark.parametrize("case", list(BAD_ARGUMENTS))
def test_bad_arguments_raise_value_errors_naming_them(case, rng):
    changes, message = BAD_ARGUMENTS[case]
    kwargs = _with_prior({**_valid_args(rng), **changes})
    for function in (beta_fixed_point, blr_update, log_evidence):
        with pytest.raises(ValueError, match=message) as info:
            function(**kwargs)
        _assert_one_line(info)


BAD_ITERATION = {
    "num-iters-negative": (dict(num_iters=-1), "num_iters must be a non-negative int"),
    "num-iters-float": (dict(num_iters=2.0), "num_iters must be a non-negative int"),
    "rule-unknown": (dict(rule="em"), "rule must be one of"),
    "beta-bounds": (
        dict(beta_prior=BetaPrior(beta_min=2.0, beta_max=1.0)),
        "beta_prior needs beta_min <= beta_max",
    ),
    "beta-min-zero": (
        dict(beta_prior=BetaPrior(beta_min=0.0)),
        "beta_prior.beta_min must be a positive number",
    ),
    "beta-max-vector": (
        dict(beta_prior=BetaPrior(beta_max=np.ones(2))),
        "beta_prior.beta_max must be a scalar",
    ),
    "beta-prior-nu-vector": (
        dict(beta_prior=BetaPrior(nu=np.ones(2))),
        "beta_prior.nu must be a scalar",
    ),
    "beta-prior-a-tuple": (
        dict(beta_prior=(10.0, 1.0)),
        "beta_prior must be a BetaPrior",
    ),
}


@pytest.mark.parametrize("case", list(BAD_ITERATION))
def test_bad_iteration_options_raise_value_errors(case, rng):
    changes, message = BAD_ITERATION[case]
    with pytest.raises(ValueError, match=message) as info:
        beta_fixed_point(**_with_prior(_valid_args(rng)), **changes)
    _assert_one_line(info)


# A bad prior, with the message naming it: (prior from the valid mean, message).
BAD_PRIORS = {
    "mean-shape": (
        lambda m: IsotropicPrior(np.zeros((2, 5)), 1.0),
        r"prior.mean must have shape \(2, 4\).*, got \(2, 5\)",
    ),
    "mean-unbatched": (
        lambda m: IsotropicPrior(m[0], 1.0),
        r"prior.mean must have shape \(2, 4\).*, got \(4,\)",
    ),
    "scale-vector": (
        lambda m: IsotropicPrior(m, np.ones(2)),
        r"prior.scale must be a scalar, got shape \(2,\)",
    ),
    "scale-per-action": (
        lambda m: IsotropicPrior(m, np.ones((2, 1))),
        r"prior.scale must be a scalar, got shape \(2, 1\)",
    ),
    "scale-zero": (
        lambda m: IsotropicPrior(m, 0.0),
        "prior.scale must be a positive number, got 0.0",
    ),
    "a-bare-mean": (  # the former (prior_mean, sigma) call, one argument short
        lambda m: m,
        r"prior must be an IsotropicPrior\(mean, scale\) or a "
        r"FullCovariancePrior\(mean, cov\), got an array of shape",
    ),
    "a-plain-tuple": (
        lambda m: (m, 1.0),
        r"prior must be an IsotropicPrior\(mean, scale\) or a "
        r"FullCovariancePrior\(mean, cov\), got tuple",
    ),
}


@pytest.mark.parametrize("case", list(BAD_PRIORS))
def test_bad_prior_raises_a_one_line_value_error_naming_it(case, rng):
    """Every function that takes a prior checks it, eagerly and at trace time (jit),
    with one line that names the prior's field."""
    make_prior, message = BAD_PRIORS[case]
    args = _valid_args(rng)
    phi, y, mask = args["phi"], args["y"], args["mask"]
    prior = make_prior(args["prior_mean"])
    post = blr_update(**_with_prior(args))
    calls = {
        "blr_update": lambda f, p: f(blr_update)(phi, y, p, 1.0, mask),
        "log_evidence": lambda f, p: f(log_evidence)(phi, y, p, 1.0, mask),
        "beta_fixed_point": lambda f, p: f(beta_fixed_point)(phi, y, p, 1.0),
        "kl_posterior_prior": lambda f, p: f(kl_posterior_prior)(post, p),
        "kl_predictive": lambda f, p: f(kl_predictive)(phi, post, p, 1.0),
    }
    # Traced values are not read (as for beta): under jit only the shapes are checked.
    transforms = [lambda fn: fn] + ([jax.jit] if case != "scale-zero" else [])
    for name, call in calls.items():
        for transform in transforms:
            with pytest.raises(ValueError, match=message) as info:
                call(transform, prior)
            assert not isinstance(info.value, AssertionError), name
            _assert_one_line(info)


def test_kl_functions_check_their_arguments(rng):
    args = _valid_args(rng)
    post = blr_update(**_with_prior(args))
    prior = IsotropicPrior(args["prior_mean"], 1.0)
    with pytest.raises(ValueError, match="prior.mean must have shape"):
        kl_posterior_prior(post, IsotropicPrior(np.zeros((2, 5)), 1.0))
    with pytest.raises(ValueError, match="prior.scale must be a positive number"):
        kl_posterior_prior(post, IsotropicPrior(args["prior_mean"], -1.0))
    with pytest.raises(ValueError, match="beta must be a positive number"):
        kl_predictive(args["phi"], post, prior, 0.0)
    with pytest.raises(ValueError, match="prior.mean must have shape"):
        kl_predictive(args["phi"], post, IsotropicPrior(np.zeros((2, 5)), 1.0), 1.0)
    with pytest.raises(ValueError, match="posterior.mean must have shape"):
        kl_predictive(
            args["phi"][0], post, IsotropicPrior(args["prior_mean"][0], 1.0), 1.0
        )


# ------------------------------------------------------------------------- layering


def test_importing_blr_pulls_in_neither_flax_nor_gymnax():
    code = (
        "import sys, ipblr_jax.blr, ipblr_jax.blr_posterior, ipblr_jax.linalg, "
        "ipblr_jax.priors, ipblr_jax.targets, ipblr_jax; "
        "bad = [m for m in ('flax', 'gymnax') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr
