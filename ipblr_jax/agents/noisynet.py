"""``noisynet``: factorised noisy layers (Fortunato et al., 2018); noise to act.

The noise is resampled at every env step to act (or held for an episode with
``draw=episode``), and drawn apart for the online and the target net in each loss.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from ipblr_jax.agents.base import DRAWS, Agent, AgentOptions, Family, NoHParams
from ipblr_jax.networks import NoisyQNetwork
from ipblr_jax.options import check_choice, check_number


@dataclasses.dataclass(frozen=True)
class NoisyOptions(AgentOptions):
    """NoisyNet's static options.

    Attributes:
        noisy_sigma_0: NoisyNet's sigma_0 (Fortunato et al.: 0.5), > 0.
        draw: how long the noise that acts is held: step (new noise every env step)
            or episode (one draw held for the episode).
    """

    noisy_sigma_0: float = 0.5
    draw: str = "step"

    def __post_init__(self) -> None:

        check_number("noisy_sigma_0", self.noisy_sigma_0, lambda v: v > 0, "> 0")
        check_choice("draw", self.draw, DRAWS)

    @property
    def held_draw(self) -> bool:
        return self.draw == "episode"


@dataclasses.dataclass(frozen=True)
class NoisyAgent(Agent):
    """``noisynet``: a noisy Q-network; ``key`` draws its noise (with
    ``draw=episode`` the episode's key, held in ``QState.draw_key``)."""

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        del state
        return self.module.apply(params, obs, key)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """Greedy on the network with the noise of ``key`` (``draw=episode``: the
        episode's held key)."""
        del hp, step
        q = self.q_values(state, state.params, obs, self.held_key(state, key))
        return jnp.argmax(q).astype(jnp.int32)


def make(static, num_actions: int, one_hot_width: int | None) -> NoisyAgent:
    module = NoisyQNetwork(
        static.hidden,
        static.feature_dim,
        static.activation,
        num_actions,
        static.options.noisy_sigma_0,
        one_hot_width,
    )
    return NoisyAgent(static, module, num_actions)


NOISYNET = Family(NoisyOptions, NoHParams, make, doc="NoisyNet DQN")
