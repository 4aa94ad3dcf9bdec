"""From ``key=value`` words to a validated plan: the keys, the presets, the runs.

The keys are the fields of the config classes, which are the one source of every
default and of the help text (their ``Attributes:`` docs): :class:`Options` (where the
command writes), :class:`ipblr_jax.harness.runner.RunSpec` (seeds and budget),
:class:`ipblr_jax.harness.distributed.Processes`, the shared fields of
:class:`ipblr_jax.config.StaticConfig` and :class:`ipblr_jax.config.HParams`, and the
groups that an env or an agent family owns: each env's options class
(:func:`ipblr_jax.envs.options_class`: DeepSea's ``size`` and ``mapping``) and each
family's ``Options`` (static) and ``HParams`` (traced) in
:data:`ipblr_jax.agents.FAMILIES`. A key that two families share (``draw``) is one
key. OmegaConf reads the words: typed values, ``null``, quoted strings and lists
``[a,b]``, checked against each field's type.

Our rule on top: a list on a hyperparameter is a sweep, the cartesian product of every
listed hyperparameter being the ``H`` points of ONE compiled run; a list on a static
key makes one run per combination, each compiled apart; every other key takes one
value. An env's or an agent's own key applies to that env or agent only: its group is
built by :func:`ipblr_jax.config.build_group`, which refuses a key that the group's
class does not have, naming the key and the owner. With a list of agents, such a key
applies to the listed agents that have it (the others run as they are) and is an
error only when none of them has it. Errors are ``ValueError`` with one line that names
the key, the bad value and what is allowed; nothing is written or compiled before the
plan is whole.
"""

from __future__ import annotations

import collections
import dataclasses
import hashlib
import itertools
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments import args, defaults
from experiments.args import (
    HPARAM,
    RUN,
    STATIC,
    Key,
    fmt,
    keys_of,
    parse_words,
)
from ipblr_jax import config as config_module
from ipblr_jax import envs
from ipblr_jax.agents import FAMILIES
from ipblr_jax.agents.blr_head import BETA_RULES, PRIORS
from ipblr_jax.config import (
    AGENTS,
    EnvConfig,
    HParams,
    StaticConfig,
    build_group,
    group_fields,
)
from ipblr_jax.harness.distributed import Processes
from ipblr_jax.harness.runner import NONFINITE, RunSpec
from ipblr_jax.networks import ACTIVATIONS

# May change when a run is resumed: the budget, and whether a diverged point stops it.
BUDGET_KEYS = ("steps", "episodes", "nonfinite")
RESULTS = Path("results")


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
# StaticConfig's own fields: the same for every agent (env and options are groups).
SHARED_STATIC_KEYS = tuple(
    k.name for k in keys_of(StaticConfig, STATIC, skip=("env", "options"))
)
SHARED_HPARAM_KEYS = tuple(k.name for k in keys_of(HParams, HPARAM, skip=("options",)))


def _family_groups() -> dict[tuple[type, type], tuple[str, ...]]:
    """The agents by their option classes (ipblr and bdqn share theirs)."""
    groups: dict[tuple[type, type], list[str]] = {}
    for agent, family in FAMILIES.items():
        groups.setdefault((family.Options, family.HParams), []).append(agent)
    return {classes: tuple(agents) for classes, agents in groups.items()}


FAMILY_GROUPS = _family_groups()
ENV_OPTION_CLASSES = dict(envs.ENV_OPTIONS)  # env id -> its own options' class


def _owned_keys() -> list[Key]:
    """The env options' keys, then each family's static and traced keys (one key per
    name: a name two families share is one key)."""
    found: dict[str, Key] = {}
    for cls in ENV_OPTION_CLASSES.values():
        for key in keys_of(cls, STATIC):
            found.setdefault(key.name, key)
    for options, hparams in FAMILY_GROUPS:
        for key in keys_of(options, STATIC) + keys_of(hparams, HPARAM):
            found.setdefault(key.name, key)
    return list(found.values())


_OWNED = _owned_keys()
ENV_OPTION_KEYS = tuple(
    dict.fromkeys(
        name for cls in ENV_OPTION_CLASSES.values() for name in group_fields(cls)
    )
)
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
RUN_FIELDS = ("label", "static", "hparams", "sweep", *SPEC_KEYS)


# Every key that some agent family owns (its static or traced options).
AGENT_OWNED_KEYS = tuple(
    dict.fromkeys(
        name
        for options, hparams in FAMILY_GROUPS
        for name in group_fields(options) + group_fields(hparams)
    )
)


def agent_keys(agent: str) -> tuple[str, ...]:
    """The keys that ``agent``'s own groups have: its static options, then its
    traced ones."""
    family = FAMILIES[agent]
    return group_fields(family.Options) + group_fields(family.HParams)


def check_own(agent: str, values: Mapping[str, Any]) -> None:
    """``build_group``'s check over every group ``agent`` owns at once: a key that
    neither its static nor its traced options have is a ``ValueError`` naming the
    key, the agent and the keys it has."""
    own = agent_keys(agent)
    schema = collections.namedtuple("AgentKeys", own, defaults=(None,) * len(own))
    build_group(schema, f"agent {agent}", values)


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


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """One compiled sweep: what ``Run(plan.spec)`` needs, with its labels."""

    label: str
    spec: RunSpec
    sweep: Mapping[str, tuple[float, ...]]  # the listed hyperparameters, in key order

    @property
    def static(self) -> StaticConfig:
        return self.spec.static

    @property
    def hparams(self) -> tuple[HParams, ...]:
        return self.spec.hparams

    def point_labels(self) -> list[str]:
        """One label per hyperparameter point: the run's label and the swept values."""
        labels = []
        for hp in self.hparams:
            flat = hp.flat()
            swept = " ".join(f"{name}={fmt(flat[name])}" for name in self.sweep)
            labels.append(f"{self.label} {swept}".strip())
        return labels

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> RunPlan:
        """The inverse of :meth:`config` (as read back from ``config.json``), strict:
        every field there and known, the static config and each point read by
        :func:`ipblr_jax.config.static_from_dict` and ``hparams_from_dict``; a
        ``ValueError`` names the first field that is wrong."""
        if not isinstance(config, Mapping):
            raise ValueError(f"a run's config must be an object, got {config!r}")
        unknown = [name for name in config if name not in RUN_FIELDS]
        if unknown:
            raise ValueError(f"run config has an unknown field {unknown[0]!r}")
        missing = [name for name in RUN_FIELDS if name not in config]
        if missing:
            raise ValueError(f"run config has no field {missing[0]!r}")
        try:
            static = config_module.static_from_dict(config["static"])
            hparams = tuple(
                _point_from_dict(static.agent, hp) for hp in config["hparams"]
            )
            if not hparams:
                raise ValueError("run config has no hyperparameter point")
            spec = RunSpec(
                static=static,
                hparams=hparams,
                **{name: config[name] for name in SPEC_KEYS},
            )
            sweep = {name: tuple(values) for name, values in config["sweep"].items()}
        except (TypeError, AttributeError, KeyError) as error:
            raise ValueError(
                f"run config cannot be read ({type(error).__name__}: {error})"
            ) from None
        own = hparams[0].flat()
        for name in sweep:
            if name not in own:
                raise ValueError(
                    f"run config sweeps {name!r}, not a hyperparameter of agent "
                    f"{static.agent}"
                )
        return cls(label=config["label"], spec=spec, sweep=sweep)

    def config(self) -> dict[str, Any]:
        """The resolved config as plain JSON values: ``static`` nested (the env and
        its options, the agent's options), each point's ``hparams`` flat."""
        spec = {
            f.name: getattr(self.spec, f.name)
            for f in dataclasses.fields(RunSpec)
            if f.name not in ("static", "hparams")
        }
        return {
            "label": self.label,
            "static": self.static.to_dict(),
            "hparams": [hp.flat() for hp in self.hparams],
            "sweep": {name: list(values) for name, values in self.sweep.items()},
            **spec,
        }


def _point_from_dict(agent: str, data: Mapping[str, Any]) -> HParams:
    """One point's ``HParams`` from its flat JSON form, every key of the agent's
    there (``hparams_from_dict`` refuses an unknown one)."""
    hp = config_module.hparams_from_dict(agent, data)
    missing = [name for name in hp.flat() if name not in data]
    if missing:
        raise ValueError(f"hyperparameter point has no field {missing[0]!r}")
    return hp


@dataclasses.dataclass(frozen=True)
class Plan:
    """Everything one command does: its runs, its output folder and options."""

    runs: tuple[RunPlan, ...]
    env_id: str
    out: Path
    options: Options
    processes: Processes = Processes()

    def config(self) -> dict[str, Any]:
        return {"env_id": self.env_id, "runs": [run.config() for run in self.runs]}


def comparable(config: Mapping[str, Any]) -> dict[str, Any]:
    """A plan's or a run's config without the budget, which may change on resume."""
    if "runs" in config:
        return {**config, "runs": [comparable(run) for run in config["runs"]]}
    return {k: v for k, v in config.items() if k not in BUDGET_KEYS}


def config_hash(config: Mapping[str, Any]) -> str:
    """8 hex digits of the SHA-256 of the config without its budget."""
    text = json.dumps(comparable(config), sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:8]


def parse_plan(argv: Sequence[str]) -> Plan:
    """Parse and validate ``key=value`` words into a :class:`Plan`.

    Raises:
        HelpRequested: on ``--help`` or ``-h``.
        ValueError: with a one-line message, on any bad input.
    """
    values = parse_words(argv, KEYS)
    env_id, runs = build_runs(values)
    options = Options(**{k: values[k] for k in OPTION_KEYS if k in values})
    processes = Processes(**{k: values[k] for k in PROCESS_KEYS if k in values})
    if processes.requested and options.keep_buffer:
        raise ValueError(
            "keep_buffer=true needs one process: a run over several processes keeps "
            "only its trained agents when it finishes"
        )
    agents = "+".join(dict.fromkeys(run.static.agent for run in runs))
    config = {"env_id": env_id, "runs": [run.config() for run in runs]}
    default_out = RESULTS / f"{env_id}-{agents}-{config_hash(config)}"
    out = Path(options.out) if options.out is not None else default_out
    return Plan(runs=runs, env_id=env_id, out=out, options=options, processes=processes)


def build_runs(
    values: Mapping[str, Any], listed: Sequence[str] | None = None
) -> tuple[str, tuple[RunPlan, ...]]:
    """The env id and the validated runs of parsed ``values``.

    ``listed``: the agents whose keys a run of one of them leaves to the others (the
    rule for a list of agents); ``None``: the agents in ``values``.
    """
    env_id = envs.resolve_env_id(values.get("env", ENV_KEY.default))
    envs.make_env(env_id)  # continuous actions fail here
    static_lists = {
        name: as_tuple(values[name]) for name in STATIC_KEYS if name in values
    }
    agents = static_lists.get("agent", (KEYS["agent"].default,))
    for agent in agents:
        config_module.check_choice("agent", agent, AGENTS)
    listed = tuple(agents if listed is None else listed)
    combos = [
        dict(zip(static_lists, combo, strict=True))
        for combo in itertools.product(*static_lists.values())
    ] or [{}]
    varying = [name for name, options in static_lists.items() if len(options) > 1]
    runs: dict[str, RunPlan] = {}
    for combo in combos:
        try:
            run = _build_run(env_id, combo, values, varying, listed)
        except ValueError as error:
            prefix = f"{_run_label(combo, varying)}: " if len(combos) > 1 else ""
            raise ValueError(f"{prefix}{error}") from None
        key = json.dumps(comparable(run.config()) | {"label": None}, sort_keys=True)
        runs.setdefault(key, run)  # e.g. agent=[ipblr,dqn] prior=[...]: dqn once
    return env_id, tuple(runs.values())


def _build_run(
    env_id: str,
    combo: Mapping[str, Any],
    values: Mapping[str, Any],
    varying: Sequence[str],
    listed: Sequence[str],
) -> RunPlan:
    agent = combo.get("agent", KEYS["agent"].default)
    family = FAMILIES[agent]
    preset = defaults.agent_defaults(env_id, agent)
    # A key of another listed agent's that this one lacks is left to that agent.
    others = {name for other in listed if other != agent for name in agent_keys(other)}
    theirs = others - set(agent_keys(agent))
    given = {k: v for k, v in combo.items() if k != "agent" and k not in theirs}
    given_hp = {k: values[k] for k in HPARAM_KEYS if k in values and k not in theirs}
    static_values = {k: v for k, v in preset.items() if k in STATIC_KEYS} | given
    hp_values = {k: v for k, v in preset.items() if k in HPARAM_KEYS} | given_hp

    env_options = {k: v for k, v in static_values.items() if k in ENV_OPTION_KEYS}
    env = envs.env_config(
        env_id, static_values.get("max_steps_in_episode"), **env_options
    )
    shared = {k: v for k, v in static_values.items() if k in SHARED_STATIC_KEYS}
    own_static = {
        k: v
        for k, v in static_values.items()
        if k not in SHARED_STATIC_KEYS + ENV_OPTION_KEYS + (MAX_STEPS_KEY.name,)
    }
    own_hp = {k: v for k, v in hp_values.items() if k not in SHARED_HPARAM_KEYS}
    check_own(agent, {**own_static, **own_hp})
    owner = f"agent {agent}"
    options = build_group(family.Options, owner, {**family.defaults, **own_static})
    static = StaticConfig(env=env, agent=agent, options=options, **shared)

    class_defaults = {
        **HParams._field_defaults,
        **family.HParams._field_defaults,
    }
    names = [n for n in HPARAM_KEYS if n in class_defaults]
    grid = {n: as_tuple(hp_values.get(n, class_defaults[n])) for n in names}
    sweep = {name: tuple(map(float, v)) for name, v in grid.items() if len(v) > 1}
    hparams = tuple(
        config_module.default_hparams(
            agent, **dict(zip(names, map(float, point), strict=True))
        )
        for point in itertools.product(*grid.values())
    )
    spec_args = {name: values[name] for name in SPEC_KEYS if name in values}
    if values.get("steps") is not None and "episodes" not in values:
        spec_args["episodes"] = 0  # a step budget alone is the whole budget
    spec = RunSpec(static=static, hparams=hparams, **spec_args)
    flat = flat_static(static)
    resolved = {name: flat.get(name) for name in varying}
    label = _run_label(resolved | {"agent": static.agent}, varying)
    return RunPlan(label=label, spec=spec, sweep=sweep)


def _run_label(combo: Mapping[str, Any], varying: Sequence[str]) -> str:
    """The agent and the static keys that vary between runs (``None``, or a key
    this run's agent or env does not have, left out)."""
    parts = [str(combo.get("agent", KEYS["agent"].default))]
    parts += [
        f"{name}={fmt(combo[name])}"
        for name in varying
        if name != "agent" and combo.get(name) is not None
    ]
    return " ".join(parts)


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
    for (options, hparams), agents in FAMILY_GROUPS.items():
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
    "defaults: a value set here; else the env's tuned value (chosen by the "
    f"reproduction's tuning, {defaults.TUNING_SOURCE}: base seed 0, 3 seeds, 300 "
    "episodes, 4 configurations per agent and env); else the agent's preset ("
    + "; ".join(f"{a}: {src}" for a, src in defaults.PRESET_SOURCES.items())
    + "); else the agent's own default, shown first."
)


def _default_text(key: Key, agents: Sequence[str] = ()) -> str:
    """A key's default (``agents``' first's, where the key is an agent's own) with
    the other ``agents``' own defaults where they differ (bdqn's prior), each agent's
    preset and each env's tuned value, if any; ``""`` when there is nothing to add."""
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
    parts += [
        f"{agent} {fmt(values[key.name])}"
        for agent, values in defaults.AGENT_PRESETS.items()
        if key.name in values
    ]
    parts += [
        f"{agent} on {env_id.split('-')[0]} {fmt(values[key.name])}"
        for (env_id, agent), values in defaults.ENV_PRESETS.items()
        if key.name in values
    ]
    tuned = {}
    for env_id, tuned_agents in defaults.TUNED.items():
        for agent, values in tuned_agents.items():
            if key.name in values:
                tuned.setdefault(agent, []).append(
                    f"{env_id.split('-')[0]} {fmt(values[key.name])}"
                )
    parts += [f"tuned {agent}: {', '.join(found)}" for agent, found in tuned.items()]
    if not parts and value == key.default:
        return ""
    return f"{fmt(value)} ({'; '.join(parts)})" if parts else fmt(value)


def as_tuple(value: Any) -> tuple:
    return value if isinstance(value, tuple) else (value,)
