"""What every agent of the family shares: the transitions, the agent state, the BLR
update's diagnostics, Adam, and the base class :class:`Agent` (the TD loss, the greedy
policy, the initial state). The agents themselves are in :mod:`ipblr_jax.agents`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn

from ipblr_jax import blr
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.targets import td_targets

PyTree = Any


class Batch(NamedTuple):
    """Transitions ``(s_t, a_t, r_t, s_{t+1}, terminated)``; ``[N, ...]`` fields.

    ``mask``: ``[N, K]`` bool, which members learn from each row (bootdqn with
    ``mask_prob < 1``); None (no leaf) otherwise. ``prior_q``, ``next_prior_q``:
    ``[N, K, A]``, bootdqn's frozen prior values at ``obs`` and ``next_obs``, stored
    with the row (``prior_cache``); None (no leaf) otherwise.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    mask: jax.Array | None = None
    prior_q: jax.Array | None = None
    next_prior_q: jax.Array | None = None


class AgentState(NamedTuple):
    """What an agent acts with: the trained agent a run folder keeps.

    Attributes:
        params: the online network's (or torso's) flax params.
        target_params: the target network's, ``theta^-``.
        posterior: the BLR head, ``[A, D]`` means and ``[A, D, D]`` eigenvectors (the
            prior ``N(0, sigma^2 I)`` for agents without a BLR head, never used).
        beta: ``[]`` noise precision, warm-started across BLR updates.
        prior_params: bootdqn: the frozen prior networks' params, ``[K, ...]``, their
            output layer scaled by ``prior_scale`` at init; None (no leaf, so the
            other agents' checkpoint layout is unchanged) for the other agents. Kept
            apart from ``params``, so Adam never sees them.
        target_draw: ipblr and bdqn with ``targets=draw``: ``[A, D]``, the head drawn
            at the last refit, which the torso's TD targets bootstrap from until the
            next; None (no leaf) otherwise.
    """

    params: PyTree
    target_params: PyTree
    posterior: blr.BLRPosterior
    beta: jax.Array
    prior_params: PyTree = None
    target_draw: PyTree = None


class HeadMetrics(NamedTuple):
    """One BLR update's diagnostics (NaN for agents without a BLR head)."""

    beta: jax.Array
    beta_bound: jax.Array  # the hyperprior's (M + nu - 2) / (nu s0^2); inf without one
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
        return blr.BLRPosterior(mean=jnp.zeros(shape), eigvecs=eye, stddev=stddev)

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
        next_q = self.bootstrap_q(state, batch.next_obs, key_target)
        target = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)
        return jnp.mean((jax.lax.stop_gradient(target) - q) ** 2)

    def bootstrap_q(self, state: AgentState, next_obs: jax.Array, key) -> jax.Array:
        """The TD loss's target values ``[N, A]`` at ``next_obs [N, obs]``: the target
        network's (a BLR head at its posterior mean)."""
        return self.q_values(state.target_params, state.posterior, next_obs, key)

    def head_update(
        self, state: AgentState, hp: HParams, batch: Batch, valid=None, key=None
    ) -> tuple[AgentState, HeadMetrics]:
        """The BLR head update (Algorithm 1 line 16); a no-op without a BLR head."""
        del hp, batch, valid, key
        nan = jnp.full((), jnp.nan, jnp.float32)
        fields = HeadMetrics._fields[:-1]
        return state, HeadMetrics(**dict.fromkeys(fields, nan), failed=jnp.int32(0))
