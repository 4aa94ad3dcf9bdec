"""``ipblr`` and ``bdqn``: a torso ``phi_theta`` with a per-action Bayesian linear head.

The head's prior (``informative``: the last posterior mean, or ``zero``) and its noise
precision rule (``fixed``, or Algorithm 2 with ``paper`` or ``mackay``) are options:
ipblr is ``informative`` + ``paper``, bdqn ``zero`` + ``fixed``. The agent acts by
Thompson sampling (Algorithm 1 lines 6-7) and refits the head at the start of each
block on a fresh training set (Algorithm 1 line 16).

Dimension letters: ``M`` training rows, ``A`` actions, ``D`` features.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ipblr_jax import blr, blr_posterior, replay
from ipblr_jax.agents.base import DRAWS, Agent, AgentOptions, Family, PyTree
from ipblr_jax.networks import Torso
from ipblr_jax.options import check_choice, check_int, check_number
from ipblr_jax.targets import td_targets

PRIORS = ("informative", "zero")
BETA_RULES = ("fixed", "paper", "mackay")
TARGETS = ("mean", "draw", "draw-head")


@dataclasses.dataclass(frozen=True)
class BLROptions(AgentOptions):
    """The BLR head's static options (ipblr, bdqn).

    Attributes:
        prior: BLR prior mean, informative (the last posterior mean) or zero
            (ipblr: informative; bdqn: zero).
        beta_rule: BLR noise precision rule, fixed (hp beta at every refit), or
            Algorithm 2 with paper (eq 16) or mackay (ipblr: paper; bdqn: fixed).
        blr_size: M, the BLR training set, drawn without replacement from the buffer
            (paper: 1000); while the buffer holds fewer rows, all of them.
        num_iters: Algorithm 2 iterations, >= 0 (paper: 20).
        blr_every: env steps between BLR refits (a static schedule); the first runs
            right after the warm-up.
        beta_min: Algorithm 2's lower clip for beta.
        beta_max: Algorithm 2's upper clip for beta.
        draw: how long the exploration draw is held: step (a new Thompson draw every
            env step: Algorithm 1) or episode (one standard normal draw held for the
            episode, mapped through the current posterior).
        targets: which head the TD targets bootstrap from: mean (the posterior mean,
            for the head's refit and the torso's TD loss: Algorithm 1); draw (one
            posterior draw of the head per refit, taken before it: the refit's
            targets r + gamma max_a w~_a^T phi^-(s') and the torso's TD targets until
            the next refit use it); draw-head (the refit's targets from the draw, the
            torso's from the mean).
    """

    prior: str = "informative"
    beta_rule: str = "paper"
    blr_size: int = 1000
    num_iters: int = 20
    blr_every: int = 2000
    beta_min: float = blr.BETA_MIN
    beta_max: float = blr.BETA_MAX
    draw: str = "step"
    targets: str = "mean"

    def __post_init__(self) -> None:

        check_choice("prior", self.prior, PRIORS)
        check_choice("beta_rule", self.beta_rule, BETA_RULES)
        check_choice("draw", self.draw, DRAWS)
        check_choice("targets", self.targets, TARGETS)
        check_int("blr_size", self.blr_size, 1)
        check_int("num_iters", self.num_iters, 0)
        check_int("blr_every", self.blr_every, 1)
        for name in ("beta_min", "beta_max"):
            check_number(name, getattr(self, name), lambda v: v > 0, "> 0")
        if not self.beta_min <= self.beta_max:
            raise ValueError(
                f"need beta_min <= beta_max, got {self.beta_min}, {self.beta_max}"
            )

    @property
    def block_steps(self) -> int:
        return self.blr_every

    @property
    def held_draw(self) -> bool:
        return self.draw == "episode"

    @property
    def adaptive(self) -> bool:
        """Whether beta follows Algorithm 2 (else it is ``hp.options.beta``)."""
        return self.beta_rule != "fixed"

    def check(self, static) -> None:
        if self.blr_size > static.buffer_size:
            raise ValueError(
                f"blr_size ({self.blr_size}) must not exceed buffer_size "
                f"({static.buffer_size})"
            )


class BLRHParams(NamedTuple):
    """The BLR head's traced options.

    Attributes:
        sigma: BLR prior standard deviation, prior N(m_p, sigma^2 I).
        beta: BLR noise precision: the initial one (adaptive rules) or the fixed one.
        beta_prior_nu: the adaptive beta rules: the hyperprior's pseudo-rows nu >= 0,
            beta ~ Gamma(nu / 2, rate nu s0^2 / 2); 0: none (Algorithm 2 as the
            paper has it).
        beta_prior_s0: the hyperprior's noise standard deviation s0 > 0; beta stays
            below about (M + nu - 2) / (nu s0^2) however well the data fit.
    """

    sigma: jax.Array | float = 1.0
    beta: jax.Array | float = 1.0
    beta_prior_nu: jax.Array | float = 0.0
    beta_prior_s0: jax.Array | float = 1.0

    def validate(self) -> None:

        check_number("sigma", self.sigma, lambda v: v > 0, "> 0")
        check_number("beta", self.beta, lambda v: v > 0, "> 0")
        check_number("beta_prior_nu", self.beta_prior_nu, lambda v: v >= 0, ">= 0")
        check_number("beta_prior_s0", self.beta_prior_s0, lambda v: v > 0, "> 0")


class HeadMetrics(NamedTuple):
    """One refit's diagnostics, recorded per block (``BLRAgent.refit_metrics``)."""

    beta: jax.Array
    beta_bound: jax.Array  # the hyperprior's (M + nu - 2) / (nu s0^2); inf without one
    mse_prior: jax.Array  # ||y - Phi m_p||^2 / M
    mse_first: jax.Array  # after the first posterior update (at the warm-start beta)
    mse_last: jax.Array  # after the last iteration (at the returned beta)
    trace: jax.Array  # Tr(Phi S' Phi^T), pooled over actions
    kl_posterior_prior: jax.Array  # summed over actions
    kl_predictive: jax.Array  # mean over the M rows
    failed: jax.Array  # 1 where a non-finite result was rejected (int32)


class BLRState(NamedTuple):
    """A BLR agent: its torso and its head.

    Attributes:
        params: the torso's flax params.
        target_params: the target torso's, ``theta^-``.
        posterior: the head, per action: ``[A, D]`` means, ``[A, D, D]`` eigenvectors
            and ``[A, D]`` standard deviations (``posterior_covariance`` forms the
            covariance from them, on demand).
        beta: ``[]`` noise precision, warm-started across refits.
        target_draw: ``targets=draw``: ``[A, D]``, the head drawn at the last refit,
            which the torso's TD targets bootstrap from until the next; None (no
            leaf) otherwise.
        draw_key: ``draw=episode``: the key of this episode's held standard normal
            draw (a typed PRNG key); None (no leaf) under ``draw=step``.
    """

    params: PyTree
    target_params: PyTree
    posterior: blr.BLRPosterior
    beta: jax.Array
    target_draw: PyTree = None
    draw_key: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class BLRAgent(Agent):
    """``ipblr`` and ``bdqn``: the torso ``phi_theta`` and a per-action BLR head."""

    refit_metrics = HeadMetrics

    def init(self, key: jax.Array, obs_dim: int, hp) -> BLRState:
        """Fresh torso params, the prior head ``N(0, sigma^2 I)``, the initial beta."""
        params = self.module.init(key, jnp.zeros((obs_dim,)))
        posterior = self.initial_posterior(hp.options.sigma)
        draw = None
        if self.options.targets == "draw":
            draw = jnp.zeros_like(posterior.mean)
        return BLRState(
            params=params,
            target_params=params,
            posterior=posterior,
            beta=jnp.asarray(hp.options.beta, jnp.float32),
            target_draw=draw,
        )

    def initial_posterior(self, sigma) -> blr.BLRPosterior:
        """The prior ``N(0, sigma^2 I)`` per action, before any refit."""
        dim = self.static.feature_dim
        shape = (self.num_actions, dim)
        eye = jnp.broadcast_to(jnp.eye(dim), shape + (dim,))
        stddev = jnp.full(shape, sigma, jnp.float32)
        return blr.BLRPosterior(mean=jnp.zeros(shape), eigvecs=eye, stddev=stddev)

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        """The head at its posterior mean on the features of ``params``."""
        del key
        return self.module.apply(params, obs) @ state.posterior.mean.T

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """Algorithm 1 lines 6-7: a Thompson draw from ``key`` (``draw=episode``: the
        episode's held key, mapped through the current posterior), greedy on
        ``w_a^T phi(s)``."""
        del hp, step
        w = blr_posterior.thompson_sample(self.held_key(state, key), state.posterior)
        return jnp.argmax(w @ self.module.apply(state.params, obs)).astype(jnp.int32)

    def bootstrap_q(self, state, next_obs, key):
        """Algorithm 1's TD targets' values; with ``targets=draw`` they come from the
        head drawn at the last refit (``state.target_draw``), not the mean."""
        if self.options.targets != "draw":
            return super().bootstrap_q(state, next_obs, key)
        return self.module.apply(state.target_params, next_obs) @ state.target_draw.T

    def refit(self, state, opt_state, hp, buffer, filled, key):
        """A fresh training set of ``blr_size`` rows from the buffer's first
        ``filled``, then :meth:`head_update` on it (no Adam step: ``opt_state`` comes
        back as it was)."""
        key, key_sample = jax.random.split(key)
        key_draw = None
        if self.options.targets != "mean":  # targets=mean keeps its key stream
            key_sample, key_draw = jax.random.split(key_sample)
        batch, valid = replay.sample_training_set(
            buffer, filled, key_sample, self.options.blr_size
        )
        state, metrics = self.head_update(state, hp, batch, valid, key_draw)
        return state, opt_state, metrics, key

    def head_update(self, state, hp, batch, valid=None, key=None):
        """Refit the head on a training set ``batch`` (``[M, ...]``).

        ``valid [M]`` (bool, optional) leaves rows out of the fit. Targets are
        recomputed with the target features and the current head: its mean, or with
        ``targets=draw|draw-head`` one draw ``w~`` of it from ``key`` (one per refit,
        for every row: a draw per row would average out in the regression, where
        one draw makes the targets one sampled value function); features with the
        current torso. A non-finite result keeps the previous posterior and beta and
        is counted in ``failed``.
        """
        options, posterior, own = self.options, state.posterior, hp.options
        phi = self.module.apply(state.params, batch.obs)  # [M, D]
        if options.targets == "mean":
            next_q = self.q_values(state, state.target_params, batch.next_obs)
        else:
            drawn = blr_posterior.thompson_sample(key, posterior)  # [A, D]
            next_q = self.module.apply(state.target_params, batch.next_obs) @ drawn.T
        y = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)  # [M]
        mask = jax.nn.one_hot(batch.action, self.num_actions, dtype=phi.dtype).T
        if valid is not None:
            mask = mask * jnp.asarray(valid, phi.dtype)  # [A, M]
        phi_a = jnp.broadcast_to(phi, (self.num_actions,) + phi.shape)  # [A, M, D]
        y_a = jnp.broadcast_to(y, mask.shape)  # [A, M]
        if options.prior == "informative":
            prior_mean = posterior.mean
        else:
            prior_mean = jnp.zeros_like(posterior.mean)
        prior = blr.IsotropicPrior(prior_mean, own.sigma)
        adaptive = options.adaptive
        beta_prior = blr.BetaPrior(
            own.beta_prior_nu if adaptive else 0.0,
            own.beta_prior_s0,
            options.beta_min,
            options.beta_max,
        )
        new_beta, new_posterior, history = blr.beta_fixed_point(
            phi_a,
            y_a,
            prior,
            state.beta if adaptive else own.beta,
            num_iters=options.num_iters if adaptive else 0,
            rule=options.beta_rule if adaptive else "paper",
            mask=mask,
            beta_prior=beta_prior,
        )
        kl_rows = blr_posterior.kl_predictive(phi_a, new_posterior, prior, new_beta)
        leaves = (new_beta, *new_posterior)
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in leaves]))
        kl_head = blr_posterior.kl_posterior_prior(new_posterior, prior)
        rows = jnp.maximum(jnp.sum(mask), 1)
        metrics = HeadMetrics(
            beta=new_beta,
            beta_bound=beta_prior.bound(jnp.sum(mask)),
            mse_prior=history.prior_mse,
            mse_first=history.mse[0],
            mse_last=history.mse[-1],
            trace=history.trace[-1],
            kl_posterior_prior=jnp.sum(kl_head),
            kl_predictive=jnp.sum(kl_rows * mask) / rows,
            failed=(~finite).astype(jnp.int32),
        )

        def keep(new, old):
            return jnp.where(finite, new, old)

        state = state._replace(
            posterior=jax.tree.map(keep, new_posterior, posterior),
            beta=keep(new_beta, state.beta),
        )
        if options.targets == "draw":
            state = state._replace(target_draw=keep(drawn, state.target_draw))
        return state, metrics


def make(static, num_actions: int, one_hot_width: int | None) -> BLRAgent:
    torso = Torso(static.hidden, static.feature_dim, static.activation, one_hot_width)
    return BLRAgent(static, torso, num_actions)


IPBLR = Family(
    BLROptions,
    BLRHParams,
    make,
    defaults={"prior": "informative", "beta_rule": "paper"},
    doc="IP-BLR DQN: the informative prior and Algorithm 2's adaptive beta",
)
BDQN = Family(
    BLROptions,
    BLRHParams,
    make,
    defaults={"prior": "zero", "beta_rule": "fixed"},
    doc="BDQN: a zero prior and a fixed beta",
    # The paper's beta = 100 and the small sigma it needs (with beta = 100 and
    # sigma >= 1 its head refits plain least squares and Q grows).
    presets={None: {"sigma": 0.1, "beta": 100.0}},
    preset_source="the paper's beta = 100, with the small sigma it needs",
)
