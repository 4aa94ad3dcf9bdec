"""The BLR functions' bad arguments: a one-line ``ValueError`` that names the argument
and the shape it must have, never a bare shape assertion, eagerly and under ``jit``
(where only the shapes are read). Fast: nothing trains, nothing large compiles.

The data functions' own cases (``blr_update``, ``log_evidence``, ``beta_fixed_point``
and the priors they take) are in ``tests/test_blr.py``; these are the posterior's
functions (``thompson_sample``, ``posterior_covariance``, the two KLs,
``rank_one_update``) and ``BetaPrior.bound``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ipblr_jax import (
    BetaPrior,
    BLRPosterior,
    IsotropicPrior,
    blr_update,
    kl_posterior_prior,
    kl_predictive,
    posterior_covariance,
    rank_one_update,
    thompson_sample,
)

A, N, D = 2, 6, 4
KEY = jax.random.key(0)


def per_action() -> tuple[np.ndarray, BLRPosterior, IsotropicPrior]:
    """``phi [A, N, D]``, its posterior (``mean [A, D]``) and its prior."""
    rng = np.random.default_rng(0)
    phi = rng.normal(size=(A, N, D)).astype(np.float32)
    y = rng.normal(size=(A, N)).astype(np.float32)
    prior = IsotropicPrior(np.zeros((A, D), np.float32), 1.0)
    return phi, blr_update(phi, y, prior, 1.0), prior


def single() -> BLRPosterior:
    """One regression's posterior, ``mean [D]`` (su's reward regression)."""
    _, posterior, _ = per_action()
    return jax.tree.map(lambda a: a[0], posterior)


def cut(posterior: BLRPosterior, **fields) -> BLRPosterior:
    """``posterior`` with the last entry of each named field's last axis dropped."""
    return posterior._replace(
        **{name: getattr(posterior, name)[..., :-1] for name in fields}
    )


PHI, POST, PRIOR = per_action()
ONE = single()
ROW = np.ones(D, np.float32)

# (the call, its array arguments, the message; whether jit reads the error too: a
# value check reads a plain number, which jit traces).
CASES = {
    "thompson-stddev": (
        thompson_sample,
        (KEY, cut(POST, stddev=1)),
        r"posterior.stddev must have shape \(2, 4\) for posterior.mean of shape "
        r"\(2, 4\), got \(2, 3\)",
        True,
    ),
    "thompson-eigvecs": (
        thompson_sample,
        (KEY, cut(POST, eigvecs=1)),
        r"posterior.eigvecs must have shape \(2, 4, 4\) for posterior.mean of shape "
        r"\(2, 4\), got \(2, 4, 3\)",
        True,
    ),
    "thompson-scalar-mean": (
        thompson_sample,
        (KEY, BLRPosterior(np.float32(0), np.ones(()), np.ones(()))),
        r"posterior.mean must be \[..., D\], got shape \(\)",
        True,
    ),
    "thompson-a-plain-tuple": (
        thompson_sample,
        (KEY, tuple(POST)),
        r"posterior must be a BLRPosterior\(mean, eigvecs, stddev\), got tuple",
        True,
    ),
    "covariance-stddev": (
        posterior_covariance,
        (cut(POST, stddev=1),),
        r"posterior.stddev must have shape \(2, 4\)",
        True,
    ),
    "kl-prior-stddev": (
        kl_posterior_prior,
        (cut(POST, stddev=1), PRIOR),
        r"posterior.stddev must have shape \(2, 4\) for posterior.mean",
        True,
    ),
    "kl-prior-eigvecs": (
        kl_posterior_prior,
        (cut(POST, eigvecs=1), PRIOR),
        r"posterior.eigvecs must have shape \(2, 4, 4\)",
        True,
    ),
    "kl-predictive-eigvecs": (
        lambda phi, post: kl_predictive(phi, post, PRIOR, 1.0),
        (PHI, cut(POST, eigvecs=1)),
        r"posterior.eigvecs must have shape \(2, 4, 4\)",
        True,
    ),
    "kl-predictive-stddev": (
        lambda phi, post: kl_predictive(phi, post, PRIOR, 1.0),
        (PHI, cut(POST, stddev=1)),
        r"posterior.stddev must have shape \(2, 4\)",
        True,
    ),
    "rank-one-per-action": (
        lambda post: rank_one_update(post, ROW, 1.0, 1.0),
        (POST,),
        r"posterior.mean must be \[D\], got shape \(2, 4\)",
        True,
    ),
    "rank-one-stddev": (
        lambda post: rank_one_update(post, ROW[:-1], 1.0, 1.0),
        (cut(ONE, stddev=1),),
        r"posterior.stddev must have shape \(4,\) for posterior.mean of shape "
        r"\(4,\), got \(3,\)",
        True,
    ),
    "rank-one-phi": (
        lambda phi: rank_one_update(ONE, phi, 1.0, 1.0),
        (np.ones(D + 1, np.float32),),
        r"phi must have shape \(4,\) for posterior.mean of shape \(4,\), got \(5,\)",
        True,
    ),
    "rank-one-phi-a-matrix": (
        lambda phi: rank_one_update(ONE, phi, 1.0, 1.0),
        (np.ones((1, D), np.float32),),
        r"phi must have shape \(4,\) for posterior.mean of shape \(4,\), got \(1, 4\)",
        True,
    ),
    "rank-one-y": (
        lambda y: rank_one_update(ONE, ROW, y, 1.0),
        (np.ones(1, np.float32),),
        r"y must be a scalar \(one row\), got shape \(1,\)",
        True,
    ),
    "rank-one-prior-mean": (
        lambda mean: rank_one_update(ONE, ROW, 1.0, 1.0, mean),
        (np.zeros(D - 1, np.float32),),
        r"prior_mean must have shape \(4,\) for posterior.mean of shape \(4,\), "
        r"got \(3,\)",
        True,
    ),
    "rank-one-beta-vector": (
        lambda beta: rank_one_update(ONE, ROW, 1.0, beta),
        (np.ones(2, np.float32),),
        r"beta must be a scalar, got shape \(2,\)",
        True,
    ),
    "rank-one-beta-zero": (
        lambda: rank_one_update(ONE, ROW, 1.0, 0.0),
        (),
        r"beta must be a positive number, got 0.0",
        False,
    ),
    "bound-rows-a-vector": (
        lambda rows: BetaPrior(10.0, 1.0).bound(rows),
        (np.ones(2, np.float32),),
        r"num_rows must be a scalar, got shape \(2,\)",
        True,
    ),
    "bound-nu-a-vector": (
        lambda nu: BetaPrior(nu, 1.0).bound(10.0),
        (np.ones(2, np.float32),),
        r"beta_prior.nu must be a scalar, got shape \(2,\)",
        True,
    ),
    "bound-nu-negative": (
        lambda: BetaPrior(-1.0, 1.0).bound(10.0),
        (),
        r"beta_prior.nu must be >= 0, got -1.0",
        False,
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_a_bad_argument_is_a_value_error_naming_it(case):
    function, args, message, under_jit = CASES[case]
    for transform in [lambda f: f] + ([jax.jit] if under_jit else []):
        with pytest.raises(ValueError, match=message) as info:
            transform(function)(*args)
        assert not isinstance(info.value, AssertionError), case
        assert "\n" not in str(info.value), str(info.value)


def test_good_arguments_still_run():
    """The checks refuse nothing that the functions take: both layouts, traced."""
    draw = jax.jit(thompson_sample)(KEY, POST)
    assert draw.shape == (A, D)
    assert jax.jit(posterior_covariance)(POST).shape == (A, D, D)
    assert kl_posterior_prior(POST, PRIOR).shape == (A,)
    assert kl_predictive(PHI, POST, PRIOR, 1.0).shape == (A, N)
    updated = jax.jit(rank_one_update)(ONE, ROW, jnp.float32(1), jnp.float32(2))
    assert updated.mean.shape == (D,) and updated.eigvecs.shape == (D, D)
    assert float(BetaPrior(10.0, 1.0).bound(jnp.int32(90))) == pytest.approx(9.8)
    assert float(BetaPrior().bound(90)) == float("inf")
