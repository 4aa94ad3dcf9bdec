"""ipblr-jax: randomized value functions with an informative prior (IP-BLR DQN) in JAX.

The top level holds the pure, flax-free core that other JAX agents import:
Bayesian linear regression with an informative prior (``ipblr_jax.blr``, its priors in
``ipblr_jax.priors``, what a posterior is used for in ``ipblr_jax.blr_posterior``) and
TD targets (``ipblr_jax.targets``). The agents and the training program live in
``ipblr_jax.networks``, ``ipblr_jax.agents`` and ``ipblr_jax.train`` (flax, gymnax).
"""

from ipblr_jax.blr import (
    RULES,
    BLRPosterior,
    FixedPointHistory,
    beta_fixed_point,
    blr_update,
    log_evidence,
)
from ipblr_jax.blr_posterior import (
    kl_posterior_prior,
    kl_predictive,
    posterior_covariance,
    thompson_sample,
)
from ipblr_jax.priors import BETA_MAX, BETA_MIN, BetaPrior, IsotropicPrior
from ipblr_jax.targets import td_targets

__all__ = [
    "BETA_MAX",
    "BETA_MIN",
    "RULES",
    "BLRPosterior",
    "BetaPrior",
    "FixedPointHistory",
    "IsotropicPrior",
    "beta_fixed_point",
    "blr_update",
    "kl_posterior_prior",
    "kl_predictive",
    "log_evidence",
    "posterior_covariance",
    "td_targets",
    "thompson_sample",
]

__version__ = "0.1.0"
