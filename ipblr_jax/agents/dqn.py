"""``dqn``: a linear head on the shared torso, linearly decayed epsilon-greedy."""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ipblr_jax.agents.base import Agent, AgentOptions, Family
from ipblr_jax.networks import QNetwork
from ipblr_jax.options import check_number


@dataclasses.dataclass(frozen=True)
class DQNOptions(AgentOptions):
    """dqn has no static options of its own."""


class EpsilonHParams(NamedTuple):
    """dqn's epsilon schedule, traced.

    Attributes:
        eps_start: initial epsilon, in [0, 1].
        eps_end: final epsilon, in [0, 1].
        eps_decay_steps: env steps of the linear epsilon decay, > 0.
    """

    eps_start: jax.Array | float = 1.0
    eps_end: jax.Array | float = 0.01
    eps_decay_steps: jax.Array | float = 5_000.0

    def validate(self) -> None:

        for name in ("eps_start", "eps_end"):
            check_number(name, getattr(self, name), lambda v: 0 <= v <= 1, "in [0, 1]")
        check_number("eps_decay_steps", self.eps_decay_steps, lambda v: v > 0, "> 0")


def epsilon(hp, step) -> jax.Array:
    """dqn's linearly decayed epsilon at env step ``step``."""
    own = hp.options
    frac = jnp.clip(1 - step / own.eps_decay_steps, 0, 1)
    return own.eps_end + (own.eps_start - own.eps_end) * frac


@dataclasses.dataclass(frozen=True)
class EpsilonGreedyAgent(Agent):
    """``dqn``: greedy on its Q-network, a uniform action with probability epsilon."""

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        del state, key
        return self.module.apply(params, obs)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        key_explore, key_action = jax.random.split(key)
        greedy = jnp.argmax(self.greedy_q(state, obs)).astype(jnp.int32)
        random_action = jax.random.randint(key_action, (), 0, self.num_actions)
        explore = jax.random.uniform(key_explore) < epsilon(hp, step)
        return jnp.where(explore, random_action.astype(jnp.int32), greedy)


def make(static, num_actions: int, one_hot_width: int | None) -> EpsilonGreedyAgent:
    width = (static.hidden, static.feature_dim, static.activation)
    module = QNetwork(*width, num_actions, one_hot_width)
    return EpsilonGreedyAgent(static, module, num_actions)


DQN = Family(DQNOptions, EpsilonHParams, make, doc="DQN, epsilon-greedy")
