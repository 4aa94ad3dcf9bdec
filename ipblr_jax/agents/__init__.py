"""The agents: one module per family, and :data:`FAMILIES`, the one registry.

* :mod:`~ipblr_jax.agents.blr_head`: ``ipblr`` and ``bdqn``, a torso with a
  per-action Bayesian linear head, Thompson sampling to act;
* :mod:`~ipblr_jax.agents.noisynet`: ``noisynet``, factorised noisy layers;
* :mod:`~ipblr_jax.agents.dqn`: ``dqn``, a linear head, epsilon-greedy;
* :mod:`~ipblr_jax.agents.bootdqn`: ``bootdqn``, Bootstrapped DQN with randomized
  prior functions;
* :mod:`~ipblr_jax.agents.su`: ``su``, Successor Uncertainties, a Bayesian linear
  regression on the reward carried to Q by successor features.

A family owns its network, its state, its loss, its update (what it learns from each
env step, and when: :meth:`Agent.update`) and its two option groups (static and
traced); a new agent is one more module and one more entry here. The kind is static,
so the choice of code happens at trace time; nothing is chosen by ``lax.cond``.
"""

from __future__ import annotations

from ipblr_jax.agents.base import (
    Agent,
    AgentOptions,
    Batch,
    Family,
    NoHParams,
    NoMetrics,
    QState,
    Step,
    optimizer,
)
from ipblr_jax.agents.blr_head import BDQN, IPBLR
from ipblr_jax.agents.bootdqn import BOOTDQN
from ipblr_jax.agents.dqn import DQN
from ipblr_jax.agents.noisynet import NOISYNET
from ipblr_jax.agents.su import SU

FAMILIES: dict[str, Family] = {
    "ipblr": IPBLR,
    "bdqn": BDQN,
    "noisynet": NOISYNET,
    "dqn": DQN,
    "bootdqn": BOOTDQN,
    "su": SU,
}


def make_agent(static, num_actions: int) -> Agent:
    """The agent of ``static`` (an ``ipblr_jax.config.StaticConfig``). On one-hot envs
    (DeepSea) its first layer also takes observations as indices."""
    from ipblr_jax.envs import one_hot_width

    family = FAMILIES[static.agent]
    return family.make(static, num_actions, one_hot_width(static.env))


__all__ = [
    "FAMILIES",
    "Agent",
    "AgentOptions",
    "Batch",
    "Family",
    "NoHParams",
    "NoMetrics",
    "QState",
    "Step",
    "make_agent",
    "optimizer",
]
