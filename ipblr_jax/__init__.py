"""ipblr-jax: randomized value functions with an informative prior (IP-BLR DQN) in JAX.

The top level holds the pure, flax-free core that other JAX agents import:
Bayesian linear regression with an informative prior (``ipblr_jax.blr``, its priors in
``ipblr_jax.priors``, what a posterior is used for in ``ipblr_jax.blr_posterior``) and
TD targets (``ipblr_jax.targets``). The training program (``make_train``,
``make_config``, ``default_hparams``, ``HParams``, ``StaticConfig``,
``episode_returns``) is imported from here on first use, with flax and gymnax:
importing the BLR functions alone pulls in neither. The agents live in
``ipblr_jax.agents``, the networks in ``ipblr_jax.networks``, the envs in
``ipblr_jax.envs``.
"""

from ipblr_jax.blr import (
    RULES,
    BLRPosterior,
    FixedPointHistory,
    beta_fixed_point,
    blr_update,
    log_evidence,
    rank_one_update,
)
from ipblr_jax.blr_posterior import (
    kl_posterior_prior,
    kl_predictive,
    posterior_covariance,
    thompson_sample,
)
from ipblr_jax.priors import (
    BETA_MAX,
    BETA_MIN,
    BetaPrior,
    FullCovariancePrior,
    IsotropicPrior,
)
from ipblr_jax.targets import td_targets

__all__ = [
    "BETA_MAX",
    "BETA_MIN",
    "RULES",
    "BLRPosterior",
    "BetaPrior",
    "FixedPointHistory",
    "FullCovariancePrior",
    "HParams",
    "StaticConfig",
    "TrainOutput",
    "default_hparams",
    "episode_returns",
    "make_config",
    "make_train",
    "IsotropicPrior",
    "beta_fixed_point",
    "blr_update",
    "kl_posterior_prior",
    "kl_predictive",
    "log_evidence",
    "posterior_covariance",
    "rank_one_update",
    "td_targets",
    "thompson_sample",
]

# The training program's names, imported on first use (PEP 562): module by name.
_LAZY = {
    "make_train": "ipblr_jax.train",
    "episode_returns": "ipblr_jax.train",
    "TrainOutput": "ipblr_jax.train",
    "make_config": "ipblr_jax.config",
    "default_hparams": "ipblr_jax.config",
    "HParams": "ipblr_jax.config",
    "StaticConfig": "ipblr_jax.config",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'ipblr_jax' has no attribute {name!r}")


__version__ = "0.1.0"
