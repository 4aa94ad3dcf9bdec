"""The command line's help text: every key with its default and its meaning, in
sections by owner (the run's keys, the shared ones, then each env's and each agent
family's own), with each agent's presets and the choices."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

from experiments.command import args
from experiments.command.args import HPARAM, RUN, STATIC, Key, fmt, keys_of
from experiments.command.keys import (
    CHOICES,
    ENV_OPTION_CLASSES,
    KEYS,
    MAX_STEPS_KEY,
)
from ipblr_jax import config as config_module
from ipblr_jax import envs
from ipblr_jax.agents import FAMILIES
from ipblr_jax.config import OPTION_GROUPS, HParams, StaticConfig, group_fields

INTRO = """Trains agents; writes config.json, metrics.npz, summary.json and curves.png
to out. Values: ints, floats (1e-3), true/false, strings, null, lists [a,b,c]. Rerunning
the same command resumes an interrupted run, or prints a finished one's summary.

examples:
  python -m experiments.run env=CartPole agent=[ipblr,bdqn,noisynet]
  python -m experiments.run env=Acrobot beta_rule=fixed beta=[0.1,1,100]
  python -m experiments.run env=DeepSea size=20 agent=bootdqn ensemble_size=10"""

EXIT_CODES = (
    "exit codes: 0 done, 2 bad input, 3 non-finite loss (checkpoint kept), 4 another "
    "process of a multi-process run lost (checkpoints kept), 130 Ctrl-C, 143 SIGTERM "
    "(the last checkpoint kept: rerun the same command to resume)."
)
OWNERS_NOTE = (
    "an env's or an agent's own key (its section below the shared ones) applies to "
    "that env or agent only, and is an error elsewhere (agent=dqn sigma=1, "
    "env=CartPole size=20). With a list of agents it applies to the listed agents "
    "that have it, the others running as they are, and is an error only when none "
    "of them has it (agent=[ipblr,dqn] prior=zero: ipblr with prior=zero, dqn as it "
    "is, once)."
)

STATIC_TITLE = "compiled in; a list makes one run per combination"
HPARAM_TITLE = "traced; a list makes a sweep in one compiled call"


def help_text(
    program: str = "experiments.run", keys: Mapping[str, Key] = KEYS, intro=INTRO
) -> str:
    """The keys of ``program`` in sections (the run's, the shared ones, then each env's
    and each agent family's own), with each agent's presets, the choices, the limits."""

    def section(title: str, section_keys, agents: Sequence[str] = ()):
        chosen = [_with_choices(k) for k in section_keys if k.name in keys]
        shown = {k.name: _default_text(k, agents) for k in chosen}
        return title, chosen, {name: text for name, text in shown.items() if text}

    shared = [MAX_STEPS_KEY, *keys_of(StaticConfig, STATIC, skip=("env", "options"))]
    sections = [
        section(
            "run keys (one value each)", [k for k in keys.values() if k.group == RUN]
        ),
        section(f"shared static fields ({STATIC_TITLE})", shared),
        section(
            f"shared hyperparameters ({HPARAM_TITLE})",
            keys_of(HParams, HPARAM, skip=("options",)),
        ),
    ]
    for env_id, cls in ENV_OPTION_CLASSES.items():
        title = f"env {env_id}: its own options ({STATIC_TITLE})"
        sections.append(section(title, keys_of(cls, STATIC)))
    for (options, hparams), agents in OPTION_GROUPS.items():
        owner = f"agent{'s' if len(agents) > 1 else ''} {', '.join(agents)}"
        title = f"{owner}: static options ({STATIC_TITLE})"
        sections.append(section(title, keys_of(options, STATIC), agents))
        title = f"{owner}: hyperparameters ({HPARAM_TITLE})"
        sections.append(section(title, keys_of(hparams, HPARAM), agents))
    limits = ", ".join(f"{k} {v}" for k, v in envs.PAPER_MAX_STEPS.items())
    notes = [
        f"episode limits (max_steps_in_episode=null): {limits}; others: the env's own.",
        OWNERS_NOTE,
    ]
    if program == "experiments.run":
        notes.append(EXIT_CODES)
    notes.append(DEFAULTS_NOTE)
    return args.help_text(program, keys, intro, notes=notes, sections=sections)


def _with_choices(key: Key) -> Key:
    if key.name not in CHOICES:
        return key
    return dataclasses.replace(
        key, help=f"{key.help} One of: {', '.join(CHOICES[key.name])}."
    )


DEFAULTS_NOTE = (
    "defaults: a value set here; else the agent's preset ("
    + "; ".join(
        f"{agent}: {family.preset_source}"
        for agent, family in FAMILIES.items()
        if family.preset_source
    )
    + "); else the agent's own default, shown first. The studies' tuned values are "
    "not defaults here: a study's figure command gives each of its runs the values "
    "its tuning chose (python -m experiments.paper --help)."
)


def _default_text(key: Key, agents: Sequence[str] = ()) -> str:
    """A key's default (``agents``' first's, where the key is an agent's own) with
    the other ``agents``' own defaults where they differ (bdqn's prior) and each
    agent's presets (its family's, on every env, then each env's own), if any; ``""``
    when there is nothing to add."""
    value = key.default
    parts = []
    if agents and key.name in group_fields(FAMILIES[agents[0]].Options):
        own = {a: config_module.group_dict(FAMILIES[a].options()) for a in agents}
        value = own[agents[0]][key.name]
        parts += [
            f"{a} {fmt(own[a][key.name])}"
            for a in agents[1:]
            if own[a][key.name] != value
        ]
    presets = [
        (agent, env_id, values)
        for agent, family in FAMILIES.items()
        for env_id, values in family.presets.items()
        if key.name in values
    ]
    parts += [
        f"{agent} {fmt(values[key.name])}"
        for agent, env_id, values in presets
        if env_id is None
    ]
    parts += [
        f"{agent} on {env_id.split('-')[0]} {fmt(values[key.name])}"
        for agent, env_id, values in presets
        if env_id is not None
    ]
    if not parts and value == key.default:
        return ""
    return f"{fmt(value)} ({'; '.join(parts)})" if parts else fmt(value)
