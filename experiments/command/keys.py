"""The command line's keys, from the config classes that own them.

Every key is a field of a config class: its type, its default and its help text (the
class's ``Attributes:`` docs) come from there. The run's keys (one value each) are
``env``, :class:`ipblr_jax.harness.runner.RunSpec`'s fields (seeds and budget),
:class:`Options`' (where the command writes) and
:class:`ipblr_jax.harness.distributed.Processes`'. The static keys (a list: one run
each) and the hyperparameters (a list: a sweep) are the shared fields of
:class:`ipblr_jax.config.StaticConfig` and :class:`ipblr_jax.config.HParams`, and the
fields of the groups that an env or an agent family owns: each env's options class
(:func:`ipblr_jax.envs.options_class`: DeepSea's ``size`` and ``mapping``) and each
family's ``Options`` (static) and ``HParams`` (traced), grouped by
:data:`ipblr_jax.config.OPTION_GROUPS`. A name that two families share (``draw``) is
one key.

Who owns a key is the library's to say (:mod:`ipblr_jax.config`: ``agent_keys``,
``env_keys``, the shared fields), and an owned key applies to its owner only: the
library's constructors refuse it elsewhere, naming the key and the owner. This module
only types and documents the keys.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

from experiments.command import args
from experiments.command.args import HPARAM, RUN, STATIC, Key, keys_of
from ipblr_jax import envs
from ipblr_jax.agents.blr_head import BETA_RULES, PRIORS
from ipblr_jax.config import (
    AGENT_OPTION_KEYS,
    AGENTS,
    ENV_OPTION_KEYS,
    OPTION_GROUPS,
    EnvConfig,
    HParams,
    StaticConfig,
    agent_keys,
)
from ipblr_jax.harness.distributed import Processes
from ipblr_jax.harness.runner import NONFINITE, RunSpec
from ipblr_jax.networks import ACTIVATIONS

CHOICES = {
    "agent": AGENTS,
    "prior": PRIORS,
    "beta_rule": BETA_RULES,
    "activation": tuple(ACTIVATIONS),
    "nonfinite": NONFINITE,
}


@dataclasses.dataclass(frozen=True)
class Options:
    """Where a command writes, and what it keeps.

    Attributes:
        out: output folder; null: results/<env>-<agent>-<hash>.
        resume: resume from out's checkpoint if there is one.
        overwrite: replace a finished run in out.
        keep_buffer: keep the replay buffer in a finished run's checkpoint (by default
            only the trained agents are kept).
    """

    out: str | None = None
    resume: bool = True
    overwrite: bool = False
    keep_buffer: bool = False


ENV_KEY = Key(
    "env",
    RUN,
    str,
    "CartPole-v1",
    "gymnax id, one of the paper's short names (CartPole, MountainCar, Acrobot), "
    "DeepSea (bsuite's, with size) or a probe env id.",
)
MAX_STEPS_KEY = Key(
    "max_steps_in_episode",
    STATIC,
    int,
    None,
    args.field_docs(EnvConfig)["max_steps_in_episode"]
    + " null: the paper's limit where it gives one, else the env's own.",
)
SPEC_KEYS = tuple(k.name for k in keys_of(RunSpec, RUN, skip=("static", "hparams")))
OPTION_KEYS = tuple(f.name for f in dataclasses.fields(Options))
PROCESS_KEYS = tuple(f.name for f in dataclasses.fields(Processes))
ENV_OPTION_CLASSES = dict(envs.ENV_OPTIONS)  # env id -> its own options' class


def _owned_keys() -> list[Key]:
    """The env options' keys, then each family's static and traced keys (one key per
    name: a name two families share is one key)."""
    found: dict[str, Key] = {}
    for cls in ENV_OPTION_CLASSES.values():
        for key in keys_of(cls, STATIC):
            found.setdefault(key.name, key)
    for options, hparams in OPTION_GROUPS:
        for key in keys_of(options, STATIC) + keys_of(hparams, HPARAM):
            found.setdefault(key.name, key)
    return list(found.values())


_OWNED = _owned_keys()
_ALL_KEYS = (
    [ENV_KEY]
    + keys_of(RunSpec, RUN, skip=("static", "hparams"))
    + keys_of(Options, RUN)
    + keys_of(Processes, RUN)
    + [MAX_STEPS_KEY]
    + [k for k in _OWNED if k.name in ENV_OPTION_KEYS]
    + keys_of(StaticConfig, STATIC, skip=("env", "options"))
    + [k for k in _OWNED if k.group == STATIC and k.name not in ENV_OPTION_KEYS]
    + keys_of(HParams, HPARAM, skip=("options",))
    + [k for k in _OWNED if k.group == HPARAM]
)
KEYS: dict[str, Key] = {key.name: key for key in _ALL_KEYS}
STATIC_KEYS = tuple(k.name for k in _ALL_KEYS if k.group == STATIC)
HPARAM_KEYS = tuple(k.name for k in _ALL_KEYS if k.group == HPARAM)


def agent_takes(agent: str, name: str) -> bool:
    """Whether ``agent`` takes the key ``name``: any key but another agent's own."""
    return name not in AGENT_OPTION_KEYS or name in agent_keys(agent)


def flat_static(static: StaticConfig | Mapping[str, Any]) -> dict[str, Any]:
    """A run's static config as one flat dict of the command's keys, with
    ``env_id``: the env's id, episode limit and own options, the shared fields, and
    the agent's own options. ``static``: a ``StaticConfig`` or its JSON form."""
    data = static.to_dict() if isinstance(static, StaticConfig) else static
    env = data["env"]
    shared = {k: v for k, v in data.items() if k not in ("env", "options")}
    return {
        "env_id": env["env_id"],
        "max_steps_in_episode": env["max_steps_in_episode"],
        **env["options"],
        **shared,
        **data["options"],
    }
