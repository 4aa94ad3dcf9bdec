"""The priors that the BLR functions take: on the weights, and on the noise precision.

* :class:`IsotropicPrior` ``(mean, scale)``: the weights' prior ``N(mean, scale^2 I)``
  (the paper's Definition 1, ``scale = sigma``);
* :class:`FullCovariancePrior` ``(mean, cov)``: the weights' prior ``N(mean, cov)``;
* :class:`BetaPrior` ``(nu, s0, beta_min, beta_max)``: what is known of the noise
  precision beta before the data: an optional Gamma hyperprior, on the interval beta is
  clipped to.

All are NamedTuples, so pytrees: their array fields are traced under ``jit`` and mapped
under ``vmap``, and the kind of a prior (its Python type) is fixed at trace time.

**Kinds of weight prior.** A prior's kind is read in one place, :func:`check_prior`,
at trace time: every public BLR function calls it. Two kinds:

* :class:`IsotropicPrior` ``(mean, scale)``: ``N(m, sigma^2 I)``;
* :class:`FullCovariancePrior` ``(mean, cov)``: ``N(m, S0)``, ``cov [..., D, D]``
  symmetric positive definite (exact sequential Bayes: the last posterior, covariance
  and all, as the next prior).

A full-covariance prior is reduced to the isotropic case in ``blr._prepare``: with
``S0 = L L^T`` and ``w = m + L u``, the regression of ``y`` on ``phi`` with the prior
``N(m, S0)`` is that of ``y - phi m`` on ``phi L`` with the prior ``N(0, I)`` on ``u``.
The log evidence, the beta updates and the fixed point's history are the same numbers;
the posterior maps back (``blr._map_back``) as ``m' = m + L m'_u``, with the factor
``L V`` in ``eigvecs``: ``S' = (L V) diag(stddev^2) (L V)^T``. ``thompson_sample`` and
``posterior_covariance`` take that factor as it is (they need no orthonormal one); the
two KLs in ``blr_posterior`` use the general Gaussian formulas for this kind.
"""

from __future__ import annotations

from numbers import Real
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

BETA_MIN = 1e-6
BETA_MAX = 1e8


class IsotropicPrior(NamedTuple):
    """The weights' prior ``N(mean, scale^2 I)``.

    Attributes:
        mean: ``[D]`` prior mean ``m_p`` (``[A, D]``: one per action).
        scale: ``[]`` prior standard deviation ``sigma > 0``, shared by every weight
            (and action).
    """

    mean: ArrayLike
    scale: ArrayLike


class FullCovariancePrior(NamedTuple):
    """The weights' prior ``N(mean, cov)`` with a full covariance.

    Attributes:
        mean: ``[D]`` prior mean ``m`` (``[A, D]``: one per action).
        cov: ``[D, D]`` (``[A, D, D]``) prior covariance ``S0``, symmetric positive
            definite (its Cholesky factor is taken; a matrix that is not gives NaN).
    """

    mean: ArrayLike
    cov: ArrayLike


class BetaPrior(NamedTuple):
    """The noise precision's prior: ``Gamma(nu / 2, rate nu s0^2 / 2)`` on
    ``[beta_min, beta_max]``.

    The Gamma's log density in beta, ``(nu / 2 - 1) log beta - nu s0^2 beta / 2``, adds
    ``rows = nu - 2`` rows and ``sq = nu s0^2`` squared residual to the beta update: the
    fixed point becomes ``beta (T + R + sq) = M + rows`` (docs/deviations.md, item 16).
    ``nu = 0`` is no hyperprior at all (``rows = sq = 0``, so every update is bit for
    bit the one without it), not the ``nu -> 0`` limit (Jeffreys' ``1 / beta``). beta is
    clipped to ``[beta_min, beta_max]`` after every update: the prior's support.

    Attributes:
        nu: ``[]`` the hyperprior's pseudo-rows, ``>= 0`` (0: none).
        s0: ``[]`` their noise standard deviation, ``> 0``.
        beta_min, beta_max: ``[]`` the interval of beta, ``0 < beta_min <= beta_max``.
    """

    nu: ArrayLike = 0.0
    s0: ArrayLike = 1.0
    beta_min: ArrayLike = BETA_MIN
    beta_max: ArrayLike = BETA_MAX

    def pseudo_rows(self, dtype) -> tuple[jax.Array, jax.Array]:
        """``(rows, sq)``: ``nu - 2`` (0 without a hyperprior) and ``nu s0^2``."""
        nu, s0 = jnp.asarray(self.nu, dtype), jnp.asarray(self.s0, dtype)
        return jnp.where(nu > 0, nu - 2, 0).astype(dtype), nu * s0**2

    def bound(self, num_rows) -> jax.Array:
        """``(M + nu - 2) / (nu s0^2)``: the beta of an exact fit; inf without a
        hyperprior. ``num_rows``: ``[]`` M."""
        check_beta_prior(self)
        if jnp.shape(num_rows) != ():
            raise ValueError(
                f"num_rows must be a scalar, got shape {jnp.shape(num_rows)}"
            )
        dtype = jnp.result_type(num_rows, self.nu, self.s0, jnp.float32)
        rows, sq = self.pseudo_rows(dtype)
        safe = jnp.where(sq > 0, sq, 1)
        return jnp.where(sq > 0, (num_rows + rows) / safe, jnp.inf)


def is_number(value) -> bool:
    """A plain (host) number, whose value the checks read; arrays are not read."""
    return isinstance(value, Real) or (
        isinstance(value, np.ndarray) and value.ndim == 0
    )


def check_scalar(name: str, value) -> None:
    """Plain numbers must be positive; arrays must be scalars (traced ones are not
    read)."""
    if is_number(value):
        if not float(value) > 0:
            raise ValueError(f"{name} must be a positive number, got {value!r}")
        return
    shape = jnp.shape(value)
    if shape != ():
        raise ValueError(f"{name} must be a scalar, got shape {shape}")


def _kind(value) -> str:
    """What ``value`` is, for an error message: an array's shape, or its type."""
    if hasattr(value, "shape") and hasattr(value, "dtype"):
        return f"an array of shape {tuple(value.shape)}"
    return type(value).__name__


def check_prior(
    prior, mean_shape: tuple[int, ...], context: str = ""
) -> IsotropicPrior | FullCovariancePrior:
    """The one place that reads a weight prior's kind, at trace time: checks ``prior``
    (an :class:`IsotropicPrior` or a :class:`FullCovariancePrior`) for a mean of shape
    ``mean_shape`` and returns it.

    ``context`` ends the shape error's message (``" for phi of shape (2, 20, 4)"``).
    """
    if not isinstance(prior, (IsotropicPrior, FullCovariancePrior)):
        raise ValueError(
            "prior must be an IsotropicPrior(mean, scale) or a "
            f"FullCovariancePrior(mean, cov), got {_kind(prior)}"
        )
    if jnp.shape(prior.mean) != mean_shape:
        raise ValueError(
            f"prior.mean must have shape {mean_shape}{context}, "
            f"got {jnp.shape(prior.mean)}"
        )
    if isinstance(prior, IsotropicPrior):
        check_scalar("prior.scale", prior.scale)
        return prior
    cov_shape = mean_shape + mean_shape[-1:]
    if jnp.shape(prior.cov) != cov_shape:
        raise ValueError(
            f"prior.cov must have shape {cov_shape}{context}, "
            f"got {jnp.shape(prior.cov)}"
        )
    return prior


def check_beta_prior(beta_prior) -> BetaPrior:
    """``beta_prior`` checked (plain numbers by value, arrays by shape); None: none."""
    if beta_prior is None:
        return BetaPrior()
    if not isinstance(beta_prior, BetaPrior):
        raise ValueError(
            "beta_prior must be a BetaPrior(nu, s0, beta_min, beta_max) or None, "
            f"got {_kind(beta_prior)}"
        )
    nu = beta_prior.nu
    if is_number(nu) and not float(nu) >= 0:
        raise ValueError(f"beta_prior.nu must be >= 0, got {nu!r}")
    if not is_number(nu) and jnp.shape(nu) != ():
        raise ValueError(f"beta_prior.nu must be a scalar, got shape {jnp.shape(nu)}")
    for field in ("s0", "beta_min", "beta_max"):
        check_scalar(f"beta_prior.{field}", getattr(beta_prior, field))
    low, high = beta_prior.beta_min, beta_prior.beta_max
    if is_number(low) and is_number(high) and not float(low) <= float(high):
        raise ValueError(
            "beta_prior needs beta_min <= beta_max, "
            f"got beta_min={low!r}, beta_max={high!r}"
        )
    return beta_prior
