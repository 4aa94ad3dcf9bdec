"""``bootdqn``: Bootstrapped DQN with randomized prior functions (Osband et al., 2018).

``K`` members, each ``Q_k(s) = f_{theta_k}(s) + beta p_k(s)`` (eq 5): ``f`` the
trainable network and ``p`` a frozen random network of the same shape (dqn's torso
and linear head), ``beta = prior_scale``. Member params are stacked ``[K, ...]`` and
the members are vmapped. It acts greedily on one member, held for the episode; its
greedy values are the ensemble mean.

Dimension letters: ``N`` batch, ``A`` actions, ``K`` members.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp

from ipblr_jax.agents.base import Agent, AgentOptions, Batch, Family, PyTree
from ipblr_jax.networks import QNetwork, obs_batch_shape
from ipblr_jax.options import check_bool, check_int, check_number
from ipblr_jax.targets import td_targets


@dataclasses.dataclass(frozen=True)
class EnsembleOptions(AgentOptions):
    """bootdqn's static options.

    Attributes:
        ensemble_size: K, the ensemble's members (bsuite: 20).
        mask_prob: the probability that a member learns from a transition, drawn per
            transition and member when it enters the buffer, in (0, 1] (bsuite: 1,
            every member learns from every transition).
        prior_cache: store each transition's frozen prior values, ``[K, A]`` at
            ``s_t`` and at ``s_{t+1}``, in the buffer when it enters, so that the TD
            loss reads them instead of running the K priors on the minibatch twice a
            step (the same values, computed on one row instead of on the batch; a
            third of the loss's arithmetic).
    """

    ensemble_size: int = 20
    mask_prob: float = 1.0
    prior_cache: bool = True

    def __post_init__(self) -> None:

        check_int("ensemble_size", self.ensemble_size, 1)
        check_number("mask_prob", self.mask_prob, lambda v: 0 < v <= 1, "in (0, 1]")
        check_bool("prior_cache", self.prior_cache)

    @property
    def held_draw(self) -> bool:
        return True  # one member per episode: its only way to explore

    @property
    def masked(self) -> bool:
        """``mask_prob < 1``: the buffer holds a ``[K]`` mask per row."""
        return self.mask_prob < 1


class EnsembleHParams(NamedTuple):
    """bootdqn's traced options.

    Attributes:
        prior_scale: the scale of each member's frozen random prior network, >= 0
            (Osband et al., 2018; bsuite: 5).
    """

    prior_scale: jax.Array | float = 5.0

    def validate(self) -> None:

        check_number("prior_scale", self.prior_scale, lambda v: v >= 0, ">= 0")


class EnsembleBatch(NamedTuple):
    """bootdqn's buffer rows: the transition's fields (:class:`Batch`'s), then its
    own; ``[N, ...]`` fields.

    ``mask``: ``[N, K]`` bool, which members learn from each row (``mask_prob < 1``);
    None (no leaf) otherwise. ``prior_q``, ``next_prior_q``: ``[N, K, A]``, the frozen
    priors' values at ``obs`` and ``next_obs``, stored with the row
    (``prior_cache``); None (no leaf) otherwise.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array
    mask: jax.Array | None = None
    prior_q: jax.Array | None = None
    next_prior_q: jax.Array | None = None


class EnsembleState(NamedTuple):
    """bootdqn's members, their priors and the episode's member.

    Attributes:
        params: the members' flax params, stacked ``[K, ...]``.
        target_params: the members' target params, ``theta^-``.
        prior_params: the frozen prior networks' params, ``[K, ...]``, their output
            layer scaled by ``prior_scale`` at init. Kept apart from ``params``, so
            Adam never sees them.
        draw_key: the key that holds this episode's member (:meth:`EnsembleAgent.
            held_member`), a typed PRNG key.
    """

    params: PyTree
    target_params: PyTree
    prior_params: PyTree
    draw_key: jax.Array | None = None


@dataclasses.dataclass(frozen=True)
class EnsembleAgent(Agent):
    """``bootdqn``: ``K`` vmapped Q-networks, each with a frozen prior network. With
    ``prior_cache`` the buffer stores each row's prior values (:meth:`prior_q_values`),
    which the TD loss reads."""

    def init(self, key: jax.Array, obs_dim: int, hp) -> EnsembleState:
        """``K`` trainable networks and ``K`` frozen priors, each from its own key."""
        key_members, key_prior = jax.random.split(key)
        obs = jnp.zeros((obs_dim,))
        init_members = jax.vmap(lambda k: self.module.init(k, obs))
        size = self.options.ensemble_size
        params = init_members(jax.random.split(key_members, size))
        prior = init_members(jax.random.split(key_prior, size))
        # beta p_k(s) is p_k's own output layer scaled by beta: fold it in once.
        scale = hp.options.prior_scale
        head = jax.tree.map(lambda x: x * scale, prior["params"]["head"])
        prior = {"params": {**prior["params"], "head": head}}
        return EnsembleState(params=params, target_params=params, prior_params=prior)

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
        size = self.options.ensemble_size
        chex.assert_shape(q, (size, *obs_batch_shape(obs), None))
        return q

    def prior_q_values(self, prior_params, obs: jax.Array) -> jax.Array:
        """The frozen priors' values ``[..., K, A]`` at observations ``[..., obs]`` (or
        one-hot indices ``[...]``), in the buffer's layout (``prior_cache``)."""
        apply = jax.vmap(self.module.apply, in_axes=(0, None))
        prior = jnp.moveaxis(apply(prior_params, obs), 0, -2)
        size = self.options.ensemble_size
        chex.assert_shape(prior, (*obs_batch_shape(obs), size, None))
        return prior

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        """The ensemble mean ``[..., A]`` of the members ``params``."""
        del key
        return jnp.mean(self.member_q_values(params, state.prior_params, obs), 0)

    def held_member(self, key: jax.Array) -> jax.Array:
        """The member ``[]`` (int32) that ``key`` holds: uniform over the ``K``."""
        return jax.random.randint(key, (), 0, self.options.ensemble_size, jnp.int32)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """Greedy on the episode's member (held by ``state.draw_key``: a member per
        episode); only that member's network runs."""
        del hp, step
        chex.assert_equal(obs_batch_shape(obs), ())
        member = self.held_member(self.held_key(state, key))

        def pick(tree):
            return jax.tree.map(lambda x: x[member], tree)

        q = self.module.apply(pick(state.params), obs)
        q = q + self.module.apply(pick(state.prior_params), obs)
        return jnp.argmax(q).astype(jnp.int32)

    def td_loss(self, params, state, hp, batch: EnsembleBatch | Batch, key):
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
        # bootdqn's rows, or plain transitions (a Batch: no mask, no stored priors).
        batch = EnsembleBatch(*batch)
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

    def init_buffer(self, transitions: Batch) -> EnsembleBatch:
        """The empty rows: the transitions, the bootstrap mask ``[size, K]``
        (``mask_prob < 1``) and the priors' values ``[size, K, A]`` at both ends of
        each row (``prior_cache``), as zeros."""
        rows = (transitions.reward.shape[0], self.options.ensemble_size)
        extras = {}
        if self.options.masked:
            extras["mask"] = jnp.zeros(rows, bool)
        if self.options.prior_cache:
            priors = jnp.zeros((*rows, self.num_actions))
            extras["prior_q"] = extras["next_prior_q"] = priors
        return EnsembleBatch(*transitions, **extras)

    def row(self, state, key, transition: Batch):
        """A new row: the transition, its bootstrap mask ``[K]`` (Bernoulli(mask_prob),
        Osband et al., 2016; drawn from ``key``, which is split only then) and its
        priors' values."""
        extras = {}
        if self.options.masked:
            key, key_mask = jax.random.split(key)
            shape = (self.options.ensemble_size,)
            extras["mask"] = jax.random.bernoulli(
                key_mask, self.options.mask_prob, shape
            )
        if self.options.prior_cache:
            rows = jnp.stack([transition.obs, transition.next_obs])
            prior_q, next_prior_q = self.prior_q_values(state.prior_params, rows)
            extras["prior_q"], extras["next_prior_q"] = prior_q, next_prior_q
        return key, EnsembleBatch(*transition, **extras)


def make(static, num_actions: int, one_hot_width: int | None) -> EnsembleAgent:
    width = (static.hidden, static.feature_dim, static.activation)
    module = QNetwork(*width, num_actions, one_hot_width)
    return EnsembleAgent(static, module, num_actions)


BOOTDQN = Family(
    EnsembleOptions,
    EnsembleHParams,
    make,
    doc="Bootstrapped DQN with randomized prior functions",
    presets={
        # bsuite's boot_dqn learning rate (bsuite/baselines/jax/boot_dqn/agent.py).
        None: {"lr": 1e-3},
        # bsuite's boot_dqn on its own env: MLP [50, 50] (ReLU) members and priors,
        # batch 128, replay 10,000 from 128 transitions on, a target copy every 4
        # steps (one SGD step per env step). K = 20 and prior_scale = 5 are the field
        # defaults. The priors' values are computed on each minibatch there
        # (prior_cache off): the committed DeepSea control ran so, and the library's
        # default (on) would change its numerics by float rounding.
        "DeepSea-bsuite": {
            "hidden": 50,
            "feature_dim": 50,
            "activation": "relu",
            "batch_size": 128,
            "buffer_size": 10_000,
            "warmup": 128,
            "target_period": 4,
            "prior_cache": False,
        },
    },
    preset_source="bsuite's boot_dqn",
)
