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

import chex
import jax
import jax.numpy as jnp

from ipblr_jax import blr, blr_posterior, envs
from ipblr_jax.agent_base import (  # noqa: F401  (the family's shared types, here too)
    Agent,
    AgentState,
    Batch,
    HeadMetrics,
    PyTree,
    optimizer,
)
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.networks import NoisyQNetwork, QNetwork, Torso, obs_batch_shape
from ipblr_jax.targets import td_targets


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

    def init(self, key: jax.Array, obs_dim: int, hp: HParams) -> AgentState:
        state = super().init(key, obs_dim, hp)
        if self.static.targets != "draw":
            return state
        return state._replace(target_draw=jnp.zeros_like(state.posterior.mean))

    def bootstrap_q(self, state, next_obs, key):
        """Algorithm 1's TD targets' values; with ``targets=draw`` they come from the
        head drawn at the last refit (``state.target_draw``), not the mean."""
        if self.static.targets != "draw":
            return super().bootstrap_q(state, next_obs, key)
        return self.module.apply(state.target_params, next_obs) @ state.target_draw.T

    def head_update(self, state, hp, batch, valid=None, key=None):
        """Refit the head on a fresh training set ``batch`` (``[M, ...]``).

        ``valid [M]`` (bool, optional) leaves rows out of the fit. Targets are
        recomputed with the target features and the current head: its mean, or with
        ``targets=draw|draw-head`` one draw ``w~`` of it from ``key`` (one per refit,
        for every row: a draw per row would average out in the regression, where
        one draw makes the targets one sampled value function); features with the
        current torso. A non-finite result keeps the previous posterior and beta and
        is counted in ``failed``.
        """
        static, posterior = self.static, state.posterior
        phi = self.module.apply(state.params, batch.obs)  # [M, D]
        if static.targets == "mean":
            next_q = self.q_values(state.target_params, posterior, batch.next_obs)
        else:
            drawn = blr_posterior.thompson_sample(key, posterior)  # [A, D]
            next_q = self.module.apply(state.target_params, batch.next_obs) @ drawn.T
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
        prior = blr.IsotropicPrior(prior_mean, hp.sigma)
        adaptive = static.beta_rule != "fixed"
        beta_prior = blr.BetaPrior(
            hp.beta_prior_nu if adaptive else 0.0,
            hp.beta_prior_s0,
            static.beta_min,
            static.beta_max,
        )
        new_beta, new_posterior, history = blr.beta_fixed_point(
            phi_a,
            y_a,
            prior,
            state.beta if adaptive else hp.beta,
            num_iters=static.num_iters if adaptive else 0,
            rule=static.beta_rule if adaptive else "paper",
            mask=mask,
            beta_prior=beta_prior,
        )
        kl_rows = blr_posterior.kl_predictive(phi_a, new_posterior, prior, new_beta)
        leaves = (new_beta, *new_posterior)
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(x)) for x in leaves]))
        bound = beta_prior.bound(jnp.sum(mask))
        metrics = HeadMetrics(
            beta=new_beta,
            beta_bound=bound,
            mse_prior=history.prior_mse,
            mse_first=history.mse[0],
            mse_last=history.mse[-1],
            trace=history.trace[-1],
            kl_posterior_prior=jnp.sum(
                blr_posterior.kl_posterior_prior(new_posterior, prior)
            ),
            kl_predictive=jnp.sum(kl_rows * mask) / jnp.maximum(jnp.sum(mask), 1),
            failed=(~finite).astype(jnp.int32),
        )
        keep = lambda new, old: jnp.where(finite, new, old)  # noqa: E731
        state = state._replace(
            posterior=jax.tree.map(keep, new_posterior, posterior),
            beta=keep(new_beta, state.beta),
        )
        if static.targets == "draw":
            state = state._replace(target_draw=keep(drawn, state.target_draw))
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
    on one member, held for the episode; its greedy values are the ensemble mean. With
    ``static.prior_cache`` the buffer stores each row's prior values
    (:meth:`prior_q_values`), which the TD loss reads.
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

    def member_q_values(
        self, params, prior_params, obs: jax.Array, prior_q: jax.Array | None = None
    ) -> jax.Array:
        """Every member's values ``[K, ..., A]`` for observations ``[..., obs]`` (or
        one-hot indices ``[...]``). ``prior_q``: the priors' values ``[..., K, A]`` at
        ``obs``, as the buffer stores them (``prior_cache``); None: computed here."""
        apply = jax.vmap(self.module.apply, in_axes=(0, None))
        if prior_q is None:
            prior = apply(prior_params, obs)
        else:
            prior = jnp.moveaxis(prior_q, -2, 0)
        q = apply(params, obs) + prior
        chex.assert_shape(q, (self.static.ensemble_size, *obs_batch_shape(obs), None))
        return q

    def prior_q_values(self, prior_params, obs: jax.Array) -> jax.Array:
        """The frozen priors' values ``[..., K, A]`` at observations ``[..., obs]`` (or
        one-hot indices ``[...]``), in the buffer's layout (``prior_cache``)."""
        apply = jax.vmap(self.module.apply, in_axes=(0, None))
        prior = jnp.moveaxis(apply(prior_params, obs), 0, -2)
        size = self.static.ensemble_size
        chex.assert_shape(prior, (*obs_batch_shape(obs), size, None))
        return prior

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
        bootstrap sample (``batch.mask``; all rows without a mask). The priors' part
        of ``Q_k`` and ``Q_k^-`` is read from the batch where it carries it
        (``prior_cache``). The sum gives each member the gradient of its own loss, so
        one Adam step on the stacked params is ``K`` independent Adam steps (Adam
        acts per parameter).
        """
        del key
        prior = state.prior_params
        q_all = self.member_q_values(params, prior, batch.obs, batch.prior_q)
        next_q = self.member_q_values(
            state.target_params, prior, batch.next_obs, batch.next_prior_q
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
