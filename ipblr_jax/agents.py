"""The five agents of one family: a frozen agent object per static config.

:func:`make_agent` is the one place that switches on the agent kind. It returns an
object that holds the flax module, the number of actions and the head options, with
pure per-point methods (no vmap here), e.g. ``agent.act(state, hp, step, key, obs)``.

* :class:`BLRAgent` is ``ipblr`` and ``bdqn``: a torso with a per-action Bayesian linear
  head whose prior (``informative`` / ``zero``) and beta rule (``fixed`` / ``paper`` /
  ``mackay``) are options, Thompson sampling to act;
* :class:`NoisyAgent` is ``noisynet``: factorised noisy layers, noise to act;
* :class:`EpsilonGreedyAgent` is ``dqn``: a linear head, epsilon-greedy;
* :class:`EnsembleAgent` is ``bootdqn``: Bootstrapped DQN with randomized prior
  functions, ``K`` vmapped Q-networks, each with a frozen prior network.

The kind is static, so the choice of code happens at trace time; nothing is chosen by
``lax.cond``.

Dimension letters: ``N`` batch, ``A`` actions, ``K`` ensemble members.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax
from flax import linen as nn

from ipblr_jax import blr, blr_posterior, envs
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.networks import NoisyQNetwork, QNetwork, Torso, obs_batch_shape
from ipblr_jax.targets import td_targets

PyTree = Any


class Batch(NamedTuple):
    """Transitions ``(s_t, a_t, r_t, s_{t+1}, terminated)``; ``[N, ...]`` fields.

    ``mask``: ``[N, K]`` bool, which members learn from each row (bootdqn with
    ``mask_prob < 1``); None (no leaf) otherwise.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    mask: jax.Array | None = None


class AgentState(NamedTuple):
    """What an agent acts with: the trained agent a run folder keeps.

    Attributes:
        params: the online network's (or torso's) flax params.
        target_params: the target network's, ``theta^-``.
        posterior: the BLR head, ``[A, D]`` means and ``[A, D, D]`` covariances (the
            prior ``N(0, sigma^2 I)`` for agents without a BLR head, never used).
        beta: ``[]`` noise precision, warm-started across BLR updates.
        prior_params: bootdqn: the frozen prior networks' params, ``[K, ...]``, their
            output layer scaled by ``prior_scale`` at init; None (no leaf, so the
            other agents' checkpoint layout is unchanged) for the other agents. Kept
            apart from ``params``, so Adam never sees them.
    """

    params: PyTree
    target_params: PyTree
    posterior: blr.BLRPosterior
    beta: jax.Array
    prior_params: PyTree = None


class HeadMetrics(NamedTuple):
    """One BLR update's diagnostics (NaN for agents without a BLR head)."""

    beta: jax.Array
    mse_prior: jax.Array  # ||y - Phi m_p||^2 / M
    mse_first: jax.Array  # after the first posterior update (at the warm-start beta)
    mse_last: jax.Array  # after the last iteration (at the returned beta)
    trace: jax.Array  # Tr(Phi S' Phi^T), pooled over actions
    kl_posterior_prior: jax.Array  # summed over actions
    kl_predictive: jax.Array  # mean over the M rows
    failed: jax.Array  # 1 where a non-finite result was rejected


def optimizer(learning_rate: jax.Array | float = 0.0) -> optax.GradientTransformation:
    """Adam with its learning rate in its state (``optax.inject_hyperparams``).

    ``init`` stores the rate given here and ``update`` reads it from the state, so the
    rate is traced and vmapped, and one optimizer updates every sweep point.
    """
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


@dataclasses.dataclass(frozen=True)
class Agent:
    """The shared part of the family: the module, ``A`` and the static options.

    Subclasses give the Q-values and the exploration; the TD loss, the greedy policy
    and the initial state are common.
    """

    static: StaticConfig
    module: nn.Module
    num_actions: int

    def init(self, key: jax.Array, obs_dim: int, hp: HParams) -> AgentState:
        """A fresh agent: new network params, the prior head, the initial beta."""
        params = self.module.init(key, jnp.zeros((obs_dim,)))
        return AgentState(
            params=params,
            target_params=params,
            posterior=self.initial_posterior(hp.sigma),
            beta=jnp.asarray(hp.beta, jnp.float32),
        )

    def init_optimizer(self, params: PyTree, hp: HParams) -> PyTree:
        """Adam's state, holding the (traced) learning rate ``hp.lr``."""
        return optimizer(hp.lr).init(params)

    def initial_posterior(self, sigma) -> blr.BLRPosterior:
        """The prior ``N(0, sigma^2 I)`` per action, before any BLR update."""
        dim = self.static.feature_dim
        shape = (self.num_actions, dim)
        eye = jnp.broadcast_to(jnp.eye(dim), shape + (dim,))
        stddev = jnp.full(shape, sigma, jnp.float32)
        return blr.BLRPosterior(
            mean=jnp.zeros(shape), cov=eye * sigma**2, eigvecs=eye, stddev=stddev
        )

    def q_values(self, params, posterior, obs, key=None) -> jax.Array:
        """``[..., A]`` Q-values; ``key`` draws NoisyNet's noise (``None``: noise-free)."""
        raise NotImplementedError

    def greedy_q(self, state: AgentState, obs: jax.Array) -> jax.Array:
        """Greedy values ``[..., A]``: the posterior mean head, or the noise-free net."""
        return self.q_values(state.params, state.posterior, obs)

    def act(self, state: AgentState, hp: HParams, step, key, obs) -> jax.Array:
        """The exploration policy's action ``[]`` for one observation ``[obs]``."""
        raise NotImplementedError

    def td_loss(self, params, state: AgentState, hp: HParams, batch: Batch, key):
        """Mean squared TD error (Algorithm 1 line 12, eq 4) of ``params`` on ``batch``.

        The BLR head is held at the posterior mean; targets use ``theta^-``.
        """
        key_online, key_target = jax.random.split(key)
        q_all = self.q_values(params, state.posterior, batch.obs, key_online)
        q = jnp.take_along_axis(q_all, batch.action[:, None], -1)[:, 0]
        next_q = self.q_values(
            state.target_params, state.posterior, batch.next_obs, key_target
        )
        target = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)
        return jnp.mean((jax.lax.stop_gradient(target) - q) ** 2)

    def head_update(
        self, state: AgentState, hp: HParams, batch: Batch, valid=None
    ) -> tuple[AgentState, HeadMetrics]:
        """The BLR head update (Algorithm 1 line 16); a no-op without a BLR head."""
        del hp, batch, valid
        nan = jnp.full((), jnp.nan, jnp.float32)
        return state, HeadMetrics(*([nan] * 7), jnp.zeros((), jnp.int32))


@dataclasses.dataclass(frozen=True)
class BLRAgent(Agent):
    """``ipblr`` and ``bdqn``: the torso ``phi_theta`` and a per-action BLR head."""

    def q_values(self, params, posterior, obs, key=None) -> jax.Array:
        del key
        return self.module.apply(params, obs) @ posterior.mean.T

    def act(self, state, hp, step, key, obs) -> jax.Array:
        # Algorithm 1 lines 6-7: a Thompson draw every step, greedy w.r.t. w_a^T phi(s).
        del hp, step
        w = blr_posterior.thompson_sample(key, state.posterior)
        return jnp.argmax(w @ self.module.apply(state.params, obs)).astype(jnp.int32)

    def head_update(self, state, hp, batch, valid=None):
        """Refit the head on a fresh training set ``batch`` (``[M, ...]``).

        ``valid [M]`` (bool, optional) leaves rows out of the fit. Targets are recomputed with the current mean and the target features, features
        with the current torso. A non-finite result keeps the previous posterior and
        beta and is counted in ``failed``.
        """
        static, posterior = self.static, state.posterior
        phi = self.module.apply(state.params, batch.obs)  # [M, D]
        next_q = self.q_values(state.target_params, posterior, batch.next_obs)
        y = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)  # [M]
        mask = jax.nn.one_hot(batch.action, self.num_actions, dtype=phi.dtype).T
        if valid is not None:
            mask = mask * jnp.asarray(valid, phi.dtype)  # [A, M]
        phi_a = jnp.broadcast_to(phi, (self.num_actions,) + phi.shape)  # [A, M, D]
        y_a = jnp.broadcast_to(y, mask.shape)  # [A, M]
        prior_mean = (
            posterior.mean
            if static.prior == "informative"
            else jnp.zeros_like(posterior.mean)
        )
        adaptive = static.beta_rule != "fixed"
        new_beta, new_posterior, history = blr.beta_fixed_point(
            phi_a,
            y_a,
            prior_mean,
            hp.sigma,
            state.beta if adaptive else hp.beta,
            num_iters=static.num_iters if adaptive else 0,
            rule=static.beta_rule if adaptive else "paper",
            mask=mask,
            beta_min=static.beta_min,
            beta_max=static.beta_max,
        )
        kl_rows = blr_posterior.kl_predictive(
            phi_a, new_posterior, prior_mean, hp.sigma, new_beta
        )
        leaves = (new_beta, *new_posterior)
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in leaves]))
        metrics = HeadMetrics(
            beta=new_beta,
            mse_prior=history.prior_mse,
            mse_first=history.mse[0],
            mse_last=history.mse[-1],
            trace=history.trace[-1],
            kl_posterior_prior=jnp.sum(
                blr_posterior.kl_posterior_prior(new_posterior, prior_mean, hp.sigma)
            ),
            kl_predictive=jnp.sum(kl_rows * mask) / jnp.maximum(jnp.sum(mask), 1),
            failed=(~finite).astype(jnp.int32),
        )
        keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
        state = state._replace(
            posterior=jax.tree.map(keep, new_posterior, posterior),
            beta=keep(new_beta, state.beta),
        )
        return state, metrics


@dataclasses.dataclass(frozen=True)
class NoisyAgent(Agent):
    """``noisynet``: noise resampled every step to act, and apart for each loss net."""

    def q_values(self, params, posterior, obs, key=None) -> jax.Array:
        del posterior
        return self.module.apply(params, obs, key)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        del hp, step
        return jnp.argmax(self.q_values(state.params, None, obs, key)).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class EpsilonGreedyAgent(Agent):
    """``dqn``: a linear head on the same torso, linearly decayed epsilon-greedy."""

    def q_values(self, params, posterior, obs, key=None) -> jax.Array:
        del posterior, key
        return self.module.apply(params, obs)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        key_explore, key_action = jax.random.split(key)
        greedy = jnp.argmax(self.greedy_q(state, obs)).astype(jnp.int32)
        random_action = jax.random.randint(key_action, (), 0, self.num_actions)
        explore = jax.random.uniform(key_explore) < epsilon(hp, step)
        return jnp.where(explore, random_action.astype(jnp.int32), greedy)


@dataclasses.dataclass(frozen=True)
class EnsembleAgent(Agent):
    """``bootdqn``: Bootstrapped DQN with randomized prior functions.

    ``K = static.ensemble_size`` members, each ``Q_k(s) = f_{theta_k}(s) + beta p_k(s)``
    (Osband et al., 2018, eq 5): ``f`` the trainable network and ``p`` a frozen random
    network of the same shape (dqn's torso and linear head), ``beta = prior_scale``.
    Member params are stacked ``[K, ...]`` and the members are vmapped. It acts greedily
    on one member, held for the episode; its greedy values are the ensemble mean.
    """

    def init(self, key: jax.Array, obs_dim: int, hp: HParams) -> AgentState:
        """``K`` trainable networks and ``K`` frozen priors, each from its own key."""
        key_members, key_prior = jax.random.split(key)
        obs = jnp.zeros((obs_dim,))
        init_members = jax.vmap(lambda k: self.module.init(k, obs))
        size = self.static.ensemble_size
        params = init_members(jax.random.split(key_members, size))
        prior = init_members(jax.random.split(key_prior, size))
        # beta p_k(s) is p_k's own output layer scaled by beta: fold it in once.
        head = jax.tree.map(lambda x: x * hp.prior_scale, prior["params"]["head"])
        prior = {"params": {**prior["params"], "head": head}}
        return AgentState(
            params=params,
            target_params=params,
            posterior=self.initial_posterior(hp.sigma),  # no BLR head: never used
            beta=jnp.asarray(hp.beta, jnp.float32),
            prior_params=prior,
        )

    def member_q_values(self, params, prior_params, obs: jax.Array) -> jax.Array:
        """Every member's values ``[K, ..., A]`` for observations ``[..., obs]`` (or
        one-hot indices ``[...]``)."""
        apply = jax.vmap(self.module.apply, in_axes=(0, None))
        q = apply(params, obs) + apply(prior_params, obs)
        chex.assert_shape(q, (self.static.ensemble_size, *obs_batch_shape(obs), None))
        return q

    def greedy_q(self, state: AgentState, obs: jax.Array) -> jax.Array:
        """The ensemble mean ``[..., A]`` of the members' values."""
        return jnp.mean(self.member_q_values(state.params, state.prior_params, obs), 0)

    def held_member(self, key: jax.Array) -> jax.Array:
        """The member ``[]`` (int32) that ``key`` holds: uniform over the ``K``."""
        return jax.random.randint(key, (), 0, self.static.ensemble_size, jnp.int32)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """Greedy on the member that ``key`` holds (the episode's key: a member per
        episode); only that member's network runs."""
        del hp, step
        chex.assert_equal(obs_batch_shape(obs), ())
        member = self.held_member(key)
        pick = lambda tree: jax.tree.map(lambda x: x[member], tree)  # noqa: E731
        q = self.module.apply(pick(state.params), obs)
        q = q + self.module.apply(pick(state.prior_params), obs)
        return jnp.argmax(q).astype(jnp.int32)

    def td_loss(self, params, state: AgentState, hp: HParams, batch: Batch, key):
        """The members' TD losses on the one minibatch, summed over the ``K``.

        Member ``k``: the mean squared TD error of ``Q_k`` against its own target
        ``r + gamma (1 - terminated) max_a Q_k^-(s', a)``, over the rows in its
        bootstrap sample (``batch.mask``; all rows without a mask). The sum gives
        each member the gradient of its own loss, so one Adam step on the stacked
        params is ``K`` independent Adam steps (Adam acts per parameter).
        """
        del key
        q_all = self.member_q_values(params, state.prior_params, batch.obs)
        next_q = self.member_q_values(
            state.target_params, state.prior_params, batch.next_obs
        )  # [K, N, A]
        q = jnp.take_along_axis(q_all, batch.action[None, :, None], -1)[..., 0]
        targets = jax.vmap(td_targets, in_axes=(None, None, None, 0))
        target = targets(batch.reward, batch.terminated, hp.gamma, next_q)  # [K, N]
        squared = (jax.lax.stop_gradient(target) - q) ** 2
        if batch.mask is None:
            return jnp.sum(jnp.mean(squared, -1))
        mask = batch.mask.T.astype(squared.dtype)  # [K, N]
        chex.assert_equal_shape((mask, squared))
        per_member = jnp.sum(mask * squared, -1) / jnp.maximum(jnp.sum(mask, -1), 1)
        return jnp.sum(per_member)


def bootstrap_mask(static: StaticConfig, key: jax.Array):
    """bootdqn with ``mask_prob < 1``: ``(key, mask)``, the key left and ``mask [K]``
    (bool, Bernoulli(mask_prob)), which members learn from a new transition (Osband
    et al., 2016). Otherwise ``(key, None)``, and the key is not split."""
    if not static.bootstrap_masked:
        return key, None
    key, key_mask = jax.random.split(key)
    shape = (static.ensemble_size,)
    return key, jax.random.bernoulli(key_mask, static.mask_prob, shape)


def epsilon(hp: HParams, step) -> jax.Array:
    """dqn's linearly decayed epsilon at env step ``step``."""
    frac = jnp.clip(1 - step / hp.eps_decay_steps, 0, 1)
    return hp.eps_end + (hp.eps_start - hp.eps_end) * frac


def make_agent(static: StaticConfig, num_actions: int) -> Agent:
    """The agent of ``static``: the one switch on the agent kind. On one-hot envs
    (DeepSea) its first layer also takes observations as indices."""
    width = (static.hidden, static.feature_dim, static.activation)
    one_hot = envs.one_hot_width(static.env_id, static.size)
    if static.is_blr:
        return BLRAgent(static, Torso(*width, one_hot), num_actions)
    if static.agent == "noisynet":
        module = NoisyQNetwork(*width, num_actions, static.noisy_sigma_0, one_hot)
        return NoisyAgent(static, module, num_actions)
    q_network = QNetwork(*width, num_actions, one_hot)
    if static.agent == "bootdqn":
        return EnsembleAgent(static, q_network, num_actions)
    return EpsilonGreedyAgent(static, q_network, num_actions)
