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

The owner of every key is known here, once: the shared fields (:data:`SHARED_STATIC`,
:data:`SHARED_TRACED`), each env's (:func:`env_keys`) and each agent family's
(:func:`agent_keys`). :func:`make_config` (static values), :func:`default_hparams`
(traced ones) and :func:`make_run_config` (both at once, as the command line gives
them) route each value to its owner and refuse, in one line, a key or a value that
the owner does not take; the command line builds its runs through them.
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
    check_names,
    check_number,
    group_dict,
    group_fields,
)

__all__ = [
    "AGENTS",
    "SHARED_STATIC",
    "SHARED_TRACED",
    "EnvConfig",
    "HParams",
    "StaticConfig",
    "agent_keys",
    "build_group",
    "default_hparams",
    "env_from_dict",
    "env_keys",
    "family_of",
    "group_dict",
    "group_fields",
    "hparams_from_dict",
    "make_config",
    "make_run_config",
    "static_from_dict",
]

AGENTS = tuple(agents.FAMILIES)  # the library's own families


def family_of(agent: str) -> agents.Family:
    """The family of ``agent`` in :data:`ipblr_jax.agents.FAMILIES` as it is now (a
    family registered after import included); ``ValueError`` naming the agents if it
    is none of them."""
    check_choice("agent", agent, tuple(agents.FAMILIES))
    return agents.FAMILIES[agent]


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
        family = family_of(self.agent)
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
        self.options.check_warmup(self)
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
        return self.options.block_steps_in(self)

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


SHARED_TRACED = tuple(name for name in HParams._fields if name != "options")


def default_hparams(agent: str, **values) -> HParams:
    """The agent's hyperparameters: ``lr`` and ``gamma`` and its own options from
    ``values`` (a flat dict), the rest at their defaults; strict like
    :func:`build_group`, and checked as the command line checks them
    (:meth:`HParams.validate`: ``lr must be > 0, got 0.0``; arrays are not read)."""
    family = family_of(agent)
    shared = {k: values.pop(k) for k in SHARED_TRACED if k in values}
    options = build_group(family.HParams, f"agent {agent}", values)
    hparams = HParams(**shared, options=options)
    hparams.validate()
    return hparams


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
    family = family_of(agent)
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


def env_keys(env_id: str) -> tuple[str, ...]:
    """The keys that the env ``env_id`` takes: its episode limit, then its own
    options."""
    return ("max_steps_in_episode", *group_fields(envs.options_class(env_id)))


def agent_keys(agent: str) -> tuple[str, ...]:
    """The keys of ``agent``'s own groups: its static options, then its traced
    ones."""
    family = family_of(agent)
    return group_fields(family.Options) + group_fields(family.HParams)


# The keys that some env owns (each env's own options; the episode limit is every
# env's) and those that some agent family owns (static or traced): every key but the
# shared ones has its owner among these.
ENV_OPTION_KEYS = tuple(
    dict.fromkeys(
        name for cls in envs.ENV_OPTIONS.values() for name in group_fields(cls)
    )
)
AGENT_OPTION_KEYS = tuple(
    dict.fromkeys(name for agent in AGENTS for name in agent_keys(agent))
)
# The families' option groups, (Options, HParams), each with the agents that share
# it (ipblr and bdqn share theirs), in the registry's order.
OPTION_GROUPS: dict[tuple[type, type], tuple[str, ...]] = {}
for _agent, _family in agents.FAMILIES.items():
    _classes = (_family.Options, _family.HParams)
    OPTION_GROUPS[_classes] = (*OPTION_GROUPS.get(_classes, ()), _agent)


def _check_taken(env_id: str, agent: str, names, taken: tuple[str, ...]) -> None:
    """``ValueError`` naming the first of ``names`` that is not in ``taken``, the keys
    that ``agent`` on ``env_id`` takes."""
    rest = [name for name in names if name not in taken]
    if rest:
        raise ValueError(
            f"{rest[0]} does not apply to agent {agent} on env {env_id}; they take "
            f"{', '.join(taken)}"
        )


def make_config(env: str, agent: str = "ipblr", **values) -> StaticConfig:
    """A :class:`StaticConfig` from flat keyword values, each routed to its owner: the
    shared fields, ``max_steps_in_episode`` and the env's own options (resolved by
    :func:`ipblr_jax.envs.env_config`), and the agent's own static options (over its
    family's defaults). A key that none of them has is a ``ValueError`` naming it.
    For example ``make_config("DeepSea", "bootdqn", size=20, ensemble_size=10)``.
    With traced values too: :func:`make_run_config`.
    """
    family = family_of(agent)
    env_id = envs.resolve_env_id(env)
    taken = (*SHARED_STATIC, *env_keys(env_id), *group_fields(family.Options))
    _check_taken(env_id, agent, values, taken)
    static, _ = make_run_config(env_id, agent, **values)
    return static


def make_run_config(
    env: str, agent: str = "ipblr", **values
) -> tuple[StaticConfig, dict[str, Any]]:
    """A run's :class:`StaticConfig` and its traced values, from one flat set of
    values of both kinds, as the command line gives them. Each key goes to its owner,
    which refuses one that it does not have, in one line naming the key, the owner
    and what the owner has: ``max_steps_in_episode`` and every env's own options to
    the env (:func:`ipblr_jax.envs.env_config`: ``size does not apply to env
    CartPole-v1; it has none``), every agent family's options, static or traced, to
    the agent (``sigma does not apply to agent dqn; its options are eps_start,
    eps_end, eps_decay_steps``), the shared fields to :class:`StaticConfig`. The
    traced values (``lr``, ``gamma`` and the agent's own) come back as given, in
    ``values``' order, for :func:`default_hparams` (which checks them); a caller may
    hold several values of one, a sweep.
    """
    family = family_of(agent)
    env_id = envs.resolve_env_id(env)
    env_names = ("max_steps_in_episode", *ENV_OPTION_KEYS)
    env_values = {k: v for k, v in values.items() if k in env_names}
    env = envs.env_config(env_id, **env_values)
    # Another agent's key goes to this agent's group, which refuses it; a family
    # registered after import owns keys that AGENT_OPTION_KEYS does not list.
    owned = {*AGENT_OPTION_KEYS, *agent_keys(agent)}
    own = {k: v for k, v in values.items() if k in owned and k not in env_values}
    check_names(agent_keys(agent), f"agent {agent}", own)
    traced_names = (*SHARED_TRACED, *group_fields(family.HParams))
    traced = {k: v for k, v in values.items() if k in traced_names}
    taken = (*SHARED_STATIC, *env_keys(env_id), *agent_keys(agent), *SHARED_TRACED)
    _check_taken(env_id, agent, values, taken)
    shared = {k: v for k, v in values.items() if k in SHARED_STATIC}
    own_static = {k: v for k, v in own.items() if k not in traced}
    options = family.options(**own_static)
    static = StaticConfig(env=env, agent=agent, options=options, **shared)
    return static, traced
