"""What every agent shares: the transitions, the refit's diagnostics, Adam, the option
groups' base, an agent family's record, and the base class :class:`Agent` (the TD
loss, the greedy policy, the no-op refit).

An agent family is one module (``ipblr_jax.agents.<family>``) with its network, its
state, its loss and its option groups, and one entry in
:data:`ipblr_jax.agents.FAMILIES`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn

from ipblr_jax.options import build_group
from ipblr_jax.targets import td_targets

PyTree = Any
BLOCK_STEPS = 2000  # env steps of a block for an agent that never refits
DRAWS = ("step", "episode")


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


class QState(NamedTuple):
    """An agent that is its network alone (dqn, noisynet).

    Attributes:
        params: the online network's flax params.
        target_params: the target network's, ``theta^-``.
    """

    params: PyTree
    target_params: PyTree


class HeadMetrics(NamedTuple):
    """One refit's diagnostics (NaN for agents that never refit)."""

    beta: jax.Array
    beta_bound: jax.Array  # the hyperprior's (M + nu - 2) / (nu s0^2); inf without one
    mse_prior: jax.Array  # ||y - Phi m_p||^2 / M
    mse_first: jax.Array  # after the first posterior update (at the warm-start beta)
    mse_last: jax.Array  # after the last iteration (at the returned beta)
    trace: jax.Array  # Tr(Phi S' Phi^T), pooled over actions
    kl_posterior_prior: jax.Array  # summed over actions
    kl_predictive: jax.Array  # mean over the M rows
    failed: jax.Array  # 1 where a non-finite result was rejected

    @classmethod
    def none(cls) -> HeadMetrics:
        """No refit: NaN everywhere, nothing failed."""
        nan = jnp.full((), jnp.nan, jnp.float32)
        fields = cls._fields[:-1]
        return cls(**dict.fromkeys(fields, nan), failed=jnp.int32(0))


class NoHParams(NamedTuple):
    """The traced options of an agent that has none of its own."""

    def validate(self) -> None:
        """Nothing to check."""


@dataclasses.dataclass(frozen=True)
class AgentOptions:
    """The static options of an agent family: a frozen dataclass of its own.

    ``block_steps`` is how many env steps a block of the loop has (one refit, then
    that many steps); ``held_draw`` whether the exploration noise is held for an
    episode (one key per episode instead of one per step); ``updates_per_step`` how
    many Adam steps, each on its own minibatch, follow each learning env step.
    """

    @property
    def block_steps(self) -> int:
        return BLOCK_STEPS

    @property
    def updates_per_step(self) -> int:
        return 1

    @property
    def held_draw(self) -> bool:
        return False

    def check(self, static) -> None:
        """``ValueError`` where the options do not fit the shared config ``static``."""
        del static


@dataclasses.dataclass(frozen=True)
class Family:
    """An agent family's record: its option groups and how to make the agent.

    Attributes:
        Options: its static options' class (a frozen dataclass).
        HParams: its traced options' class (a NamedTuple of scalars).
        make: ``make(static, num_actions, one_hot_width) -> Agent``.
        defaults: this agent's defaults of ``Options`` fields, where they differ from
            the class's own (ipblr and bdqn share a class).
        doc: one line on what the agent is.
    """

    Options: type
    HParams: type
    make: Callable[..., Agent]
    defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    doc: str = ""

    def options(self, **values) -> Any:
        """The static options: this agent's defaults, then ``values``."""

        return build_group(self.Options, "this agent", {**self.defaults, **values})


def optimizer(learning_rate: jax.Array | float = 0.0) -> optax.GradientTransformation:
    """Adam with its learning rate in its state (``optax.inject_hyperparams``).

    ``init`` stores the rate given here and ``update`` reads it from the state, so the
    rate is traced and vmapped, and one optimizer updates every sweep point.
    """
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


@dataclasses.dataclass(frozen=True)
class Agent:
    """The shared part of the family: the config, the module and ``A``.

    Subclasses give the Q-values and the exploration, and where they need them their
    own state, refit, per-step update (:meth:`observe`) and buffer rows. Methods are
    pure and per point (no vmap).
    """

    static: Any  # ipblr_jax.config.StaticConfig
    module: nn.Module
    num_actions: int

    @property
    def options(self) -> Any:
        return self.static.options

    def init(self, key: jax.Array, obs_dim: int, hp) -> PyTree:
        """A fresh agent state: new network params, the target a copy of them."""
        del hp
        params = self.module.init(key, jnp.zeros((obs_dim,)))
        return QState(params=params, target_params=params)

    def init_optimizer(self, params: PyTree, hp) -> PyTree:
        """Adam's state, holding the (traced) learning rate ``hp.lr``."""
        return optimizer(hp.lr).init(params)

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        """``[..., A]`` Q-values of the network ``params`` (online or target) with the
        rest of ``state``; ``key`` draws NoisyNet's noise (``None``: noise-free)."""
        raise NotImplementedError

    def greedy_q(self, state, obs: jax.Array) -> jax.Array:
        """Greedy values ``[..., A]`` (evaluation and the trained agent's policy)."""
        return self.q_values(state, state.params, obs)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """The exploration policy's action ``[]`` for one observation ``[obs]``."""
        raise NotImplementedError

    def td_loss(self, params, state, hp, batch: Batch, key):
        """Mean squared TD error (Algorithm 1 line 12, eq 4) of ``params`` on ``batch``;
        the targets use ``theta^-`` (:meth:`bootstrap_q`) and carry no gradient."""
        key_online, key_target = jax.random.split(key)
        q_all = self.q_values(state, params, batch.obs, key_online)
        q = jnp.take_along_axis(q_all, batch.action[:, None], -1)[:, 0]
        next_q = self.bootstrap_q(state, batch.next_obs, key_target)
        target = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)
        return jnp.mean((jax.lax.stop_gradient(target) - q) ** 2)

    def bootstrap_q(self, state, next_obs: jax.Array, key) -> jax.Array:
        """The TD loss's target values ``[N, A]`` at ``next_obs [N, obs]``: the target
        network's."""
        return self.q_values(state, state.target_params, next_obs, key)

    def refit(self, state, hp, buffer: Batch, filled, key):
        """The refit that opens each block (Algorithm 1 line 16 for a BLR head):
        ``(state, HeadMetrics, key)``. Here a no-op that leaves ``key`` unsplit."""
        del hp, buffer, filled
        return state, HeadMetrics.none(), key

    def observe(self, state, hp, key, transition: Batch, done):
        """``(state, key)`` after each env step, before its learning step: the agent's
        own per-step update from the new ``transition`` (one row; ``done`` whether the
        episode ended there), with ``key`` left after any draw it needs (su: its
        regression's rank-one update and the next episode's draw). Here a no-op that
        leaves ``key`` unsplit."""
        del hp, transition, done
        return state, key

    def buffer_extras(self, size: int) -> dict[str, jax.Array]:
        """The agent's own fields of a ``size``-row buffer (``Batch``'s optional
        fields), as zeros; none here."""
        del size
        return {}

    def row_extras(self, state, key, obs, next_obs):
        """``(key, fields)``: the agent's own fields of a new buffer row (with
        ``key`` left after any draw they need); none here."""
        del state, obs, next_obs
        return key, {}
