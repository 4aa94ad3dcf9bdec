"""Configuration: what every agent shares, and each agent's and env's own options.

A run is fixed by two objects:

* :class:`StaticConfig`, frozen and hashable, holds everything that sets a shape, a
  trip count or which code is compiled, and keys the compile cache. Its shared fields
  (the torso, the optimiser's batch, the replay, the schedule, the evaluation) are
  the same for every agent; ``env`` is an :class:`EnvConfig` that carries the env's own
  options (DeepSea's ``size`` and ``mapping``), and ``options`` is the agent's own
  static group (for ipblr and bdqn :class:`ipblr_jax.agents.blr_head.BLROptions`).
* :class:`HParams`, a pytree of traced scalars: ``lr``, ``gamma`` and ``options``, the
  agent's own traced group (for ipblr ``sigma``, ``beta`` and the beta hyperprior).
  A sweep over them and the seeds is one compiled, vmapped call.

Each group is a small frozen class that its agent (or env) module owns, so an option
that does not apply to the agent cannot be given: :func:`build_group` names the key,
the owner and what the owner allows. :func:`static_from_dict` and
:func:`hparams_from_dict` read the JSON form back, as strictly.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from ipblr_jax import agents, envs
from ipblr_jax.envs import EnvConfig
from ipblr_jax.networks import ACTIVATIONS
from ipblr_jax.options import (
    build_group,
    check_choice,
    check_int,
    check_number,
    group_dict,
    group_fields,
)

__all__ = [
    "AGENTS",
    "EnvConfig",
    "HParams",
    "StaticConfig",
    "build_group",
    "default_hparams",
    "env_from_dict",
    "group_dict",
    "group_fields",
    "hparams_from_dict",
    "make_config",
    "static_from_dict",
]

AGENTS = tuple(agents.FAMILIES)


@dataclasses.dataclass(frozen=True)
class StaticConfig:
    """Everything that is compiled in. Frozen and hashable.

    Attributes:
        env: the environment and its own options (:class:`EnvConfig`).
        agent: the agent, one of ``ipblr_jax.agents.FAMILIES``.
        options: the agent's own static options (its family's group; the family's
            defaults if not given).
        hidden: torso hidden width (paper: 50).
        feature_dim: D, the torso's output width (paper: 256).
        activation: the torso's last activation.
        buffer_size: replay buffer capacity (paper: 1e5).
        batch_size: minibatch of the per-step Adam update (paper: 64).
        warmup: env steps that only fill the buffer before learning.
        target_period: env steps between target-network copies; null: a copy at every
            episode end (the paper's rule, Algorithm 1 line 18).
        eval_episodes: greedy episodes per evaluation.
    """

    env: EnvConfig
    agent: str = "ipblr"
    options: Any = None
    hidden: int = 50
    feature_dim: int = 256
    activation: str = "tanh"
    buffer_size: int = 100_000
    batch_size: int = 64
    warmup: int = 1000
    target_period: int | None = None
    eval_episodes: int = 10

    def __post_init__(self) -> None:
        check_choice("agent", self.agent, AGENTS)
        family = agents.FAMILIES[self.agent]
        if self.options is None:
            object.__setattr__(self, "options", family.options())
        if type(self.options) is not family.Options:
            raise ValueError(
                f"agent {self.agent} takes {family.Options.__name__} options, got "
                f"{type(self.options).__name__}"
            )
        check_choice("activation", self.activation, tuple(ACTIVATIONS))
        for name in ("hidden", "feature_dim", "buffer_size", "batch_size"):
            check_int(name, getattr(self, name), 1)
        check_int("eval_episodes", self.eval_episodes, 1)
        if self.batch_size > self.buffer_size:
            raise ValueError(
                f"batch_size ({self.batch_size}) must not exceed buffer_size "
                f"({self.buffer_size})"
            )
        if isinstance(self.warmup, bool) or not isinstance(self.warmup, int):
            raise ValueError(f"warmup must be an integer, got {self.warmup!r}")
        if self.warmup < self.batch_size:
            raise ValueError(
                f"warmup must be an integer >= {self.batch_size} (the batch size), "
                f"got {self.warmup!r}"
            )
        if self.target_period is not None:
            check_int("target_period", self.target_period, 1)
        self.options.check(self)

    @property
    def env_id(self) -> str:
        return self.env.env_id

    @property
    def max_steps_in_episode(self) -> int:
        return self.env.max_steps_in_episode

    @property
    def block_steps(self) -> int:
        """Env steps between two of the agent's refits: a block of the loop."""
        return self.options.block_steps

    def replace(self, **changes) -> StaticConfig:
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form: plain values, nested groups as dicts."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["env"] = self.env.to_dict()
        out["options"] = group_dict(self.options)
        return out


class HParams(NamedTuple):
    """Scalar hyperparameters, traced.

    Each is ``[]``, or ``[P]`` when stacked for a sweep.

    Attributes:
        lr: Adam learning rate (paper: 3e-4).
        gamma: discount, in [0, 1] (paper: 0.99).
        options: the agent's own traced options (its family's group, a NamedTuple;
            ``()`` for an agent without any).
    """

    lr: jax.Array | float = 3e-4
    gamma: jax.Array | float = 0.99
    options: Any = ()

    def as_arrays(self) -> HParams:
        """Every leaf as a float32 array."""
        return jax.tree.map(lambda v: jnp.asarray(v, jnp.float32), self)

    def validate(self) -> None:
        """``ValueError`` for impossible plain values (arrays are not read)."""
        check_number("lr", self.lr, lambda v: v > 0, "> 0")
        check_number("gamma", self.gamma, lambda v: 0 <= v <= 1, "in [0, 1]")
        check = getattr(self.options, "validate", None)
        if check is not None:
            check()

    def flat(self) -> dict[str, Any]:
        """``lr``, ``gamma`` and the agent's own options, as one flat dict."""
        return {"lr": self.lr, "gamma": self.gamma, **group_dict(self.options)}


def default_hparams(agent: str, **values) -> HParams:
    """The agent's hyperparameters: ``lr`` and ``gamma`` and its own options from
    ``values`` (a flat dict), the rest at their defaults; strict like
    :func:`build_group`."""
    family = agents.FAMILIES[agent]
    shared = {k: values.pop(k) for k in ("lr", "gamma") if k in values}
    options = build_group(family.HParams, f"agent {agent}", values)
    return HParams(**shared, options=options)


def static_from_dict(data: Mapping[str, Any]) -> StaticConfig:
    """The inverse of :meth:`StaticConfig.to_dict`: strict, every field known, each
    group read by its owner; ``ValueError`` naming the first field that is wrong."""
    data = dict(data)
    names = {f.name for f in dataclasses.fields(StaticConfig)}
    unknown = [name for name in data if name not in names]
    if unknown:
        raise ValueError(f"static config has an unknown field {unknown[0]!r}")
    for name in ("env", "agent", "options"):
        if name not in data:
            raise ValueError(f"static config has no field {name!r}")
    env = env_from_dict(data.pop("env"))
    agent = data["agent"]
    check_choice("agent", agent, AGENTS)
    family = agents.FAMILIES[agent]
    options = build_group(family.Options, f"agent {agent}", data.pop("options"))
    return StaticConfig(env=env, options=options, **data)


def env_from_dict(data: Mapping[str, Any]) -> EnvConfig:
    """The inverse of :meth:`EnvConfig.to_dict`, strict."""
    data = dict(data)
    names = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = [name for name in data if name not in names]
    if unknown:
        raise ValueError(f"env config has an unknown field {unknown[0]!r}")
    env_id = data.get("env_id")
    if env_id not in envs.known_env_ids():
        raise ValueError(f"env config has an unknown env_id {env_id!r}")
    options = build_group(
        envs.options_class(env_id), f"env {env_id}", data.get("options", {})
    )
    return EnvConfig(env_id, data.get("max_steps_in_episode"), options)


def hparams_from_dict(agent: str, data: Mapping[str, Any]) -> HParams:
    """The inverse of ``HParams.flat()`` for ``agent``, strict."""
    return default_hparams(agent, **dict(data))


SHARED_STATIC = tuple(
    f.name
    for f in dataclasses.fields(StaticConfig)
    if f.name not in ("env", "agent", "options")
)


def make_config(env: str, agent: str = "ipblr", **values) -> StaticConfig:
    """A :class:`StaticConfig` from flat keyword values, each routed to its owner: the
    shared fields, ``max_steps_in_episode`` and the env's own options (resolved by
    :func:`ipblr_jax.envs.env_config`), and the agent's own static options (over its
    family's defaults). A key that none of them has is a ``ValueError`` naming it.
    For example ``make_config("DeepSea", "bootdqn", size=20, ensemble_size=10)``.
    """
    check_choice("agent", agent, AGENTS)
    family = agents.FAMILIES[agent]
    env_id = envs.resolve_env_id(env)
    env_keys = ("max_steps_in_episode", *group_fields(envs.options_class(env_id)))
    agent_keys = group_fields(family.Options)
    shared = {k: v for k, v in values.items() if k in SHARED_STATIC}
    env_values = {k: v for k, v in values.items() if k in env_keys}
    own = {k: v for k, v in values.items() if k in agent_keys}
    rest = [k for k in values if k not in {**shared, **env_values, **own}]
    if rest:
        raise ValueError(
            f"{rest[0]} does not apply to agent {agent} on env {env_id}; they take "
            f"{', '.join((*SHARED_STATIC, *env_keys, *agent_keys))}"
        )
    return StaticConfig(
        env=envs.env_config(env_id, **env_values),
        agent=agent,
        options=family.options(**own),
        **shared,
    )
