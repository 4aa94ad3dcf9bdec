"""Configuration: a frozen static config and a pytree of traced hyperparameters.

``StaticConfig`` holds everything that sets a shape, a trip count or which code is
compiled; it is hashable and keys the compile cache. ``HParams`` holds the scalars that
can be traced, so a sweep over them (and the seeds) is one compiled, vmapped call.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

AGENTS = ("ipblr", "bdqn", "noisynet", "dqn")
BLR_AGENTS = ("ipblr", "bdqn")
PRIORS = ("informative", "zero")
BETA_RULES = ("fixed", "paper", "mackay")
ACTIVATIONS = ("tanh", "relu")

# What the agent name means for the BLR head (DESIGN.md section 1, the table).
AGENT_HEAD = {"ipblr": ("informative", "paper"), "bdqn": ("zero", "fixed")}


class HParams(NamedTuple):
    """Scalar hyperparameters, traced (``[]`` each, or ``[P]`` when stacked for a sweep).

    Attributes:
        lr: Adam learning rate (paper: 3e-4).
        gamma: discount (paper: 0.99).
        sigma: BLR prior standard deviation, prior ``N(m_p, sigma^2 I)``.
        beta: initial noise precision (adaptive rules) or the fixed one.
        eps_start, eps_end, eps_decay_steps: dqn's linear epsilon schedule.
    """

    lr: jax.Array | float = 3e-4
    gamma: jax.Array | float = 0.99
    sigma: jax.Array | float = 1.0
    beta: jax.Array | float = 1.0
    eps_start: jax.Array | float = 1.0
    eps_end: jax.Array | float = 0.01
    eps_decay_steps: jax.Array | float = 5_000.0

    def as_arrays(self) -> HParams:
        return HParams(*(jnp.asarray(v, jnp.float32) for v in self))

    def validate(self) -> None:
        """``ValueError`` for impossible plain values (traced values are not read)."""
        unit = {"gamma", "eps_start", "eps_end"}  # in [0, 1]; every other field > 0
        for name, value in self._asdict().items():
            if not isinstance(value, (int, float)):
                continue
            ok = 0 <= value <= 1 if name in unit else value > 0
            if not ok:
                allowed = "in [0, 1]" if name in unit else "> 0"
                raise ValueError(f"{name} must be {allowed}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class StaticConfig:
    """Everything that is compiled in. Frozen and hashable.

    Attributes:
        env_id: gymnax id (or a probe env id).
        max_steps_in_episode: the episode time limit (truncation, bootstrapped through).
        agent: one of ``AGENTS``.
        prior: BLR prior mean, ``informative`` (last posterior mean) or ``zero``;
            ``None`` takes the agent's own (ipblr: informative, bdqn: zero). Always
            ``None`` for noisynet and dqn, which have no BLR head.
        beta_rule: ``fixed``, or Algorithm 2 with ``paper`` (eq 16) or ``mackay``;
            ``None`` takes the agent's own (ipblr: paper, bdqn: fixed).
        hidden: torso hidden width (paper: 50).
        feature_dim: ``D``, the torso's output width (paper: 256).
        activation: the torso's last activation, ``tanh`` or ``relu``.
        buffer_size: replay buffer capacity (paper: 1e5).
        batch_size: minibatch of the per-step Adam update (paper: 64).
        blr_size: ``M``, the BLR training set (paper: 1000).
        num_iters: Algorithm 2 iterations (paper: 20).
        blr_every: env steps between BLR updates (static schedule).
        warmup: env steps that only fill the buffer before learning starts; the first
            BLR update runs right after it.
        eval_episodes: greedy evaluation episodes per evaluation.
        noisy_sigma_0: NoisyNet's sigma_0 (Fortunato et al.: 0.5).
        beta_min, beta_max: Algorithm 2's clipping range for beta.
    """

    env_id: str = "CartPole-v1"
    max_steps_in_episode: int = 1000
    agent: str = "ipblr"
    prior: str | None = None
    beta_rule: str | None = None
    hidden: int = 50
    feature_dim: int = 256
    activation: str = "tanh"
    buffer_size: int = 100_000
    batch_size: int = 64
    blr_size: int = 1000
    num_iters: int = 20
    blr_every: int = 2000
    warmup: int = 1000
    eval_episodes: int = 10
    noisy_sigma_0: float = 0.5
    beta_min: float = 1e-6
    beta_max: float = 1e8

    def __post_init__(self) -> None:
        if self.agent not in AGENTS:
            raise ValueError(
                f"agent must be one of {', '.join(AGENTS)}, got {self.agent!r}"
            )
        if self.agent in AGENT_HEAD:
            prior, rule = AGENT_HEAD[self.agent]
            object.__setattr__(self, "prior", self.prior or prior)
            object.__setattr__(self, "beta_rule", self.beta_rule or rule)
        else:
            object.__setattr__(self, "prior", None)
            object.__setattr__(self, "beta_rule", None)
        choices = {"activation": ACTIVATIONS}
        if self.is_blr:
            choices.update(prior=PRIORS, beta_rule=BETA_RULES)
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        positive = (
            "max_steps_in_episode",
            "hidden",
            "feature_dim",
            "buffer_size",
            "batch_size",
            "blr_size",
            "blr_every",
            "eval_episodes",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.num_iters, int) or self.num_iters < 0:
            raise ValueError(
                f"num_iters must be an integer >= 0, got {self.num_iters!r}"
            )
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f"batch_size ({self.batch_size}) must not exceed buffer_size "
                f"({self.buffer_size})"
            )
        if self.blr_size > self.buffer_size:
            raise ValueError(
                f"blr_size ({self.blr_size}) must not exceed buffer_size ({self.buffer_size})"
            )
        needed = max(self.batch_size, self.blr_size if self.is_blr else 1)
        if not isinstance(self.warmup, int) or self.warmup < needed:
            raise ValueError(
                f"warmup must be an integer >= {needed} (the batch size"
                f"{' and blr_size' if self.is_blr else ''}), got {self.warmup!r}"
            )
        if not 0 < self.beta_min <= self.beta_max:
            raise ValueError(
                f"need 0 < beta_min <= beta_max, got {self.beta_min}, {self.beta_max}"
            )
        if self.noisy_sigma_0 <= 0:
            raise ValueError(f"noisy_sigma_0 must be > 0, got {self.noisy_sigma_0!r}")

    @property
    def is_blr(self) -> bool:
        return self.agent in BLR_AGENTS

    def replace(self, **changes) -> StaticConfig:
        return dataclasses.replace(self, **changes)
