"""Configuration: a frozen static config and a pytree of traced hyperparameters.

``StaticConfig`` holds everything that sets a shape, a trip count or which code is
compiled; it is hashable and keys the compile cache. ``HParams`` holds the scalars that
can be traced, so a sweep over them (and the seeds) is one compiled, vmapped call.

These classes are the one source of every default: the command line, its help text and
the presets read their fields (and the ``Attributes:`` docs) from here.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ipblr_jax import blr, envs
from ipblr_jax.networks import ACTIVATIONS

AGENTS = ("ipblr", "bdqn", "noisynet", "dqn", "bootdqn")
PRIORS = ("informative", "zero")
BETA_RULES = ("fixed", "paper", "mackay")
DRAWS = ("step", "episode")
MAPPINGS = ("seed", "shared")
TARGETS = ("mean", "draw", "draw-head")

# What the agent name means for the BLR head (DESIGN.md section 1, the table).
AGENT_HEAD = {"ipblr": ("informative", "paper"), "bdqn": ("zero", "fixed")}


class HParams(NamedTuple):
    """Scalar hyperparameters, traced (``[]`` each, or ``[P]`` when stacked for a sweep).

    Attributes:
        lr: Adam learning rate (paper: 3e-4).
        gamma: discount, in [0, 1] (paper: 0.99).
        sigma: BLR prior standard deviation, prior N(m_p, sigma^2 I).
        beta: BLR noise precision: the initial one (adaptive rules) or the fixed one.
        eps_start: dqn: initial epsilon, in [0, 1].
        eps_end: dqn: final epsilon, in [0, 1].
        eps_decay_steps: dqn: env steps of the linear epsilon decay.
        prior_scale: bootdqn: the scale of each member's frozen random prior network,
            >= 0 (Osband et al., 2018; bsuite: 5).
        beta_prior_nu: the adaptive beta rules: the hyperprior's pseudo-rows nu >= 0,
            beta ~ Gamma(nu / 2, rate nu s0^2 / 2); 0: none (Algorithm 2 as the
            paper has it).
        beta_prior_s0: the hyperprior's noise standard deviation s0 > 0; beta stays
            below about (M + nu - 2) / (nu s0^2) however well the data fit.
    """

    lr: jax.Array | float = 3e-4
    gamma: jax.Array | float = 0.99
    sigma: jax.Array | float = 1.0
    beta: jax.Array | float = 1.0
    eps_start: jax.Array | float = 1.0
    eps_end: jax.Array | float = 0.01
    eps_decay_steps: jax.Array | float = 5_000.0
    prior_scale: jax.Array | float = 5.0
    beta_prior_nu: jax.Array | float = 0.0
    beta_prior_s0: jax.Array | float = 1.0

    def as_arrays(self) -> HParams:
        return HParams(*(jnp.asarray(v, jnp.float32) for v in self))

    def validate(self) -> None:
        """``ValueError`` for impossible plain values (traced values are not read)."""
        unit = {"gamma", "eps_start", "eps_end"}  # in [0, 1]
        nonnegative = {"prior_scale", "beta_prior_nu"}
        for name, value in self._asdict().items():
            if not isinstance(value, (int, float)):
                continue
            if name in unit:
                ok, allowed = 0 <= value <= 1, "in [0, 1]"
            elif name in nonnegative:
                ok, allowed = value >= 0, ">= 0"
            else:
                ok, allowed = value > 0, "> 0"
            if not ok:
                raise ValueError(f"{name} must be {allowed}, got {value!r}")


@dataclasses.dataclass(frozen=True)
class StaticConfig:
    """Everything that is compiled in. Frozen and hashable.

    Attributes:
        env_id: gymnax id, one of the paper's short names (CartPole, MountainCar,
            Acrobot), DeepSea (bsuite's, with size) or a probe env id.
        max_steps_in_episode: episode time limit (truncation, bootstrapped through);
            null takes the paper's limit where it gives one, else the env's own.
        size: N of the envs built with a size (DeepSea: an N x N grid, N steps per
            episode); null: the env's own. Only for those envs.
        agent: the agent.
        prior: BLR prior mean, informative (the last posterior mean) or zero; null
            takes the agent's own. Always null for noisynet, dqn and bootdqn (no BLR
            head).
        beta_rule: BLR noise precision rule, fixed, or Algorithm 2 with paper (eq 16)
            or mackay; null takes the agent's own.
        hidden: torso hidden width (paper: 50).
        feature_dim: D, the torso's output width (paper: 256).
        activation: the torso's last activation.
        buffer_size: replay buffer capacity (paper: 1e5).
        batch_size: minibatch of the per-step Adam update (paper: 64).
        blr_size: M, the BLR training set, drawn without replacement from the buffer
            (paper: 1000); while the buffer holds fewer rows, all of them.
        num_iters: Algorithm 2 iterations, >= 0 (paper: 20).
        blr_every: env steps between BLR updates (a static schedule).
        warmup: env steps that only fill the buffer before learning; the first BLR
            update runs right after it.
        target_period: env steps between target-network copies; null: a copy at every
            episode end (the paper's rule, Algorithm 1 line 18).
        eval_episodes: greedy episodes per evaluation.
        noisy_sigma_0: NoisyNet's sigma_0 (Fortunato et al.: 0.5).
        beta_min: Algorithm 2's lower clip for beta.
        beta_max: Algorithm 2's upper clip for beta.
        draw: how long the exploration noise is held: step (a new Thompson draw, or
            NoisyNet noise, every env step: Algorithm 1) or episode (one standard
            normal draw held for the episode, mapped through the current posterior;
            bootdqn: one ensemble member held for the episode, its only draw); null:
            episode for bootdqn, step for the others. Not for dqn.
        ensemble_size: bootdqn: K, the ensemble's members (bsuite: 20).
        mask_prob: bootdqn: the probability that a member learns from a transition,
            drawn per transition and member when it enters the buffer, in (0, 1]
            (bsuite: 1, every member learns from every transition).
        prior_cache: bootdqn: store each transition's frozen prior values, ``[K, A]`` at
            ``s_t`` and at ``s_{t+1}``, in the buffer when it enters, so that the TD
            loss reads them instead of running the K priors on the minibatch twice a
            step (the same values, computed on one row instead of on the batch; a
            third of the loss's arithmetic). null: on, except on DeepSea, whose
            committed control ran without it. Only for bootdqn.
        mapping: DeepSea's action mapping (which action means "right" in each cell):
            seed (drawn from each point's seed key, fixed for its run, in training and
            evaluation: bsuite's mapping per run) or shared (gymnax's one mapping from
            key(0), for every seed and run: the results committed before this field);
            null: seed. Only for DeepSea.
        targets: ipblr, bdqn: which head the TD targets bootstrap from. mean (the
            posterior mean, for the head's refit and the torso's TD loss: Algorithm
            1); draw (one posterior draw of the head per refit, taken before it: the
            refit's targets r + gamma max_a w~_a^T phi^-(s') and the torso's TD
            targets until the next refit use it); draw-head (the refit's targets
            from the draw, the torso's from the mean). Only mean for the others.
    """

    env_id: str = "CartPole-v1"
    max_steps_in_episode: int | None = None
    size: int | None = None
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
    target_period: int | None = None
    eval_episodes: int = 10
    noisy_sigma_0: float = 0.5
    beta_min: float = blr.BETA_MIN
    beta_max: float = blr.BETA_MAX
    draw: str | None = None
    ensemble_size: int = 20
    mask_prob: float = 1.0
    prior_cache: bool | None = None
    mapping: str | None = None
    targets: str = "mean"

    def __post_init__(self) -> None:
        resolve = _setter(self)
        resolve("env_id", envs.resolve_env_id(self.env_id))
        resolve("size", envs.env_size(self.env_id, self.size))
        if self.max_steps_in_episode is None:
            limit = envs.default_max_steps(self.env_id, self.size)
            resolve("max_steps_in_episode", limit)
        choices = {
            "agent": AGENTS,
            "activation": tuple(ACTIVATIONS),
            "draw": DRAWS,
            "targets": TARGETS,
        }
        if self.agent in AGENT_HEAD:
            prior, rule = AGENT_HEAD[self.agent]
            resolve("prior", self.prior or prior)
            resolve("beta_rule", self.beta_rule or rule)
            choices.update(prior=PRIORS, beta_rule=BETA_RULES)
        elif self.agent in AGENTS:
            resolve("prior", None)
            resolve("beta_rule", None)
        resolve("draw", self.draw or ("episode" if self.agent == "bootdqn" else "step"))
        if self.agent == "bootdqn" and self.prior_cache is None:
            resolve("prior_cache", self.env_id not in envs.MAPPED)
        if self.env_id in envs.MAPPED:
            resolve("mapping", self.mapping or "seed")
            choices["mapping"] = MAPPINGS
        elif self.mapping is not None:
            raise ValueError(
                f"mapping applies to {', '.join(envs.MAPPED)} only, not to env "
                f"{self.env_id!r}"
            )
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(
                    f"{name} must be one of {', '.join(allowed)}, got {getattr(self, name)!r}"
                )
        self._check_sizes()
        self._check_agent_options()

    def _check_sizes(self) -> None:
        """``ValueError`` for sizes, counts and schedules out of range."""
        positive = (
            "max_steps_in_episode",
            "hidden",
            "feature_dim",
            "buffer_size",
            "batch_size",
            "blr_size",
            "blr_every",
            "eval_episodes",
            "ensemble_size",
        )
        for name in positive:
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
        if not isinstance(self.num_iters, int) or self.num_iters < 0:
            raise ValueError(
                f"num_iters must be an integer >= 0, got {self.num_iters!r}"
            )
        for name in ("batch_size", "blr_size"):
            if getattr(self, name) > self.buffer_size:
                raise ValueError(
                    f"{name} ({getattr(self, name)}) must not exceed buffer_size "
                    f"({self.buffer_size})"
                )
        if not isinstance(self.warmup, int) or self.warmup < self.batch_size:
            raise ValueError(
                f"warmup must be an integer >= {self.batch_size} (the batch size), "
                f"got {self.warmup!r}"
            )
        if self.target_period is not None and (
            not isinstance(self.target_period, int) or self.target_period < 1
        ):
            raise ValueError(
                f"target_period must be an integer >= 1 or null, got {self.target_period!r}"
            )

    def _check_agent_options(self) -> None:
        """``ValueError`` for the agents' own options out of range or misapplied."""
        if not 0 < self.beta_min <= self.beta_max:
            raise ValueError(
                f"need 0 < beta_min <= beta_max, got {self.beta_min}, {self.beta_max}"
            )
        if self.draw == "episode" and self.agent == "dqn":
            raise ValueError(
                "draw=episode holds a Thompson draw (ipblr, bdqn) or NoisyNet noise "
                "(noisynet) over an episode; dqn explores by epsilon and has neither"
            )
        if self.draw == "step" and self.agent == "bootdqn":
            raise ValueError(
                "draw=step is not offered for bootdqn: it holds one ensemble member "
                "for each episode (draw=episode)"
            )
        if self.targets != "mean" and not self.is_blr:
            raise ValueError(
                f"targets={self.targets} draws the BLR head (ipblr, bdqn); agent "
                f"{self.agent} has none: only targets=mean"
            )
        if self.noisy_sigma_0 <= 0:
            raise ValueError(f"noisy_sigma_0 must be > 0, got {self.noisy_sigma_0!r}")
        if self.prior_cache is not None and self.agent != "bootdqn":
            raise ValueError(
                f"prior_cache stores bootdqn's prior values; agent {self.agent} has "
                "no priors: leave it null"
            )
        if self.prior_cache is not None and not isinstance(self.prior_cache, bool):
            raise ValueError(
                f"prior_cache must be true, false or null, got {self.prior_cache!r}"
            )
        if not 0 < self.mask_prob <= 1:
            raise ValueError(f"mask_prob must be in (0, 1], got {self.mask_prob!r}")

    @property
    def is_blr(self) -> bool:
        return self.agent in AGENT_HEAD

    @property
    def bootstrap_masked(self) -> bool:
        """bootdqn with ``mask_prob < 1``: the buffer holds a ``[K]`` mask per row."""
        return self.agent == "bootdqn" and self.mask_prob < 1

    def replace(self, **changes) -> StaticConfig:
        return dataclasses.replace(self, **changes)


def upgrade_static(fields: Mapping[str, Any]) -> dict[str, Any]:
    """A saved ``StaticConfig``'s fields, with each field added since then that has no
    behaviour-keeping default set to the value that keeps the old behaviour: a
    DeepSea config without ``mapping`` ran gymnax's shared mapping, and a bootdqn
    config without ``prior_cache`` ran its priors on the minibatch."""
    fields = dict(fields)
    try:
        env_id = envs.resolve_env_id(fields.get("env_id", StaticConfig.env_id))
    except ValueError:  # not a config we can read: left to the caller to refuse
        return fields
    if env_id in envs.MAPPED and "mapping" not in fields:
        fields["mapping"] = "shared"
    if fields.get("agent") == "bootdqn" and "prior_cache" not in fields:
        fields["prior_cache"] = False
    return fields


def _setter(config):
    """Sets the resolved fields of a frozen dataclass, in its ``__post_init__``."""
    return lambda name, value: object.__setattr__(config, name, value)


def field_docs(cls) -> dict[str, str]:
    """Each field's text from a Google-style ``Attributes:`` docstring, on one line."""
    docs: dict[str, str] = {}
    name = None
    lines = (cls.__doc__ or "").split("Attributes:", 1)[-1].splitlines()
    for line in lines:
        text = line.strip()
        head, sep, rest = text.partition(": ")
        if sep and line.startswith(" " * 8) and not line.startswith(" " * 12):
            name = head
            docs[name] = rest
        elif text and name:
            docs[name] += " " + text
    return docs
