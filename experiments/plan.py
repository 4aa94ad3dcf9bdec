"""From ``key=value`` words to a validated plan: the keys, the presets, the runs.

The keys are the fields of the config dataclasses, which are the one source of every
default and of the help text (their ``Attributes:`` docs): :class:`Options` (where the
command writes), :class:`ipblr_jax.harness.runner.RunSpec` (seeds and budget),
:class:`ipblr_jax.config.StaticConfig` (compiled in) and
:class:`ipblr_jax.config.HParams` (traced). OmegaConf reads the words: typed values,
``null``, quoted strings and lists ``[a,b]``, checked against each field's type.

Our rule on top: a list on a hyperparameter is a sweep, the cartesian product of every
listed hyperparameter being the ``H`` points of ONE compiled run; a list on a static
field makes one run per combination, each compiled apart; every other key takes one
value. Errors are ``ValueError`` with one line that names the key, the bad value and
what is allowed; nothing is written or compiled before the plan is whole.
"""

from __future__ import annotations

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
from ipblr_jax.config import AGENT_HEAD, HParams, StaticConfig
from ipblr_jax.harness.distributed import Processes
from ipblr_jax.harness.runner import NONFINITE, RunSpec

# May change when a run is resumed: the budget, and whether a diverged point stops it.
BUDGET_KEYS = ("steps", "episodes", "nonfinite")
RESULTS = Path("results")


CHOICES = {
    "agent": config_module.AGENTS,
    "prior": config_module.PRIORS,
    "beta_rule": config_module.BETA_RULES,
    "activation": tuple(config_module.ACTIVATIONS),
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


_ALL_KEYS = (
    [k for k in keys_of(StaticConfig, RUN, rename={"env_id": "env"}) if k.name == "env"]
    + keys_of(RunSpec, RUN, skip=("static", "hparams"))
    + keys_of(Options, RUN)
    + keys_of(Processes, RUN)
    + keys_of(StaticConfig, STATIC, skip=("env_id",))
    + keys_of(HParams, HPARAM)
)
KEYS: dict[str, Key] = {key.name: key for key in _ALL_KEYS}
STATIC_KEYS = tuple(k.name for k in _ALL_KEYS if k.group == STATIC)
HPARAM_KEYS = tuple(k.name for k in _ALL_KEYS if k.group == HPARAM)
OPTION_KEYS = tuple(f.name for f in dataclasses.fields(Options))
PROCESS_KEYS = tuple(f.name for f in dataclasses.fields(Processes))
SPEC_KEYS = tuple(k.name for k in keys_of(RunSpec, RUN, skip=("static", "hparams")))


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
            swept = " ".join(f"{name}={fmt(getattr(hp, name))}" for name in self.sweep)
            labels.append(f"{self.label} {swept}".strip())
        return labels

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> RunPlan:
        """The inverse of :meth:`config` (as read back from ``config.json``)."""
        spec_args = {name: config[name] for name in SPEC_KEYS if name in config}
        spec = RunSpec(
            static=StaticConfig(**config["static"]),
            hparams=tuple(HParams(**hp) for hp in config["hparams"]),
            **spec_args,
        )
        sweep = {name: tuple(values) for name, values in config["sweep"].items()}
        return cls(label=config["label"], spec=spec, sweep=sweep)

    def config(self) -> dict[str, Any]:
        """The resolved config as plain JSON values."""
        spec = {
            f.name: getattr(self.spec, f.name)
            for f in dataclasses.fields(RunSpec)
            if f.name not in ("static", "hparams")
        }
        return {
            "label": self.label,
            "static": dataclasses.asdict(self.static),
            "hparams": [hp._asdict() for hp in self.hparams],
            "sweep": {name: list(values) for name, values in self.sweep.items()},
            **spec,
        }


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


def build_runs(values: Mapping[str, Any]) -> tuple[str, tuple[RunPlan, ...]]:
    """The env id and the validated runs of parsed ``values``."""
    env_id = envs.resolve_env_id(values.get("env", KEYS["env"].default))
    envs.make_env(env_id)  # continuous actions fail here
    static_lists = {
        name: as_tuple(values[name]) for name in STATIC_KEYS if name in values
    }
    agents = static_lists.get("agent", (KEYS["agent"].default,))
    for name in ("prior", "beta_rule"):
        if name in values and not any(agent in AGENT_HEAD for agent in agents):
            raise ValueError(
                f"{name} applies to {' and '.join(AGENT_HEAD)} only, "
                f"not to agent {', '.join(agents)}"
            )
    combos = [
        dict(zip(static_lists, combo, strict=True))
        for combo in itertools.product(*static_lists.values())
    ] or [{}]
    varying = [name for name, options in static_lists.items() if len(options) > 1]
    runs: dict[str, RunPlan] = {}
    for combo in combos:
        try:
            run = _build_run(env_id, combo, values, varying)
        except ValueError as error:
            prefix = f"{_run_label(combo, varying)}: " if len(combos) > 1 else ""
            raise ValueError(f"{prefix}{error}") from None
        key = json.dumps(comparable(run.config()) | {"label": None}, sort_keys=True)
        runs.setdefault(key, run)  # e.g. agent=[ipblr,dqn] prior=[...]: dqn once
    return env_id, tuple(runs.values())


def _build_run(
    env_id: str, combo: Mapping[str, Any], values: Mapping[str, Any], varying
) -> RunPlan:
    agent = combo.get("agent", KEYS["agent"].default)
    preset = defaults.agent_defaults(env_id, agent)
    static_preset, preset = defaults.split(preset, STATIC_KEYS)
    static = StaticConfig(env_id=env_id, **{**static_preset, **combo})
    options = {
        name: as_tuple(values.get(name, preset.get(name, KEYS[name].default)))
        for name in HPARAM_KEYS
    }
    sweep = {name: tuple(map(float, v)) for name, v in options.items() if len(v) > 1}
    hparams = tuple(
        HParams(*map(float, point)) for point in itertools.product(*options.values())
    )
    spec_args = {name: values[name] for name in SPEC_KEYS if name in values}
    if values.get("steps") is not None and "episodes" not in values:
        spec_args["episodes"] = 0  # a step budget alone is the whole budget
    spec = RunSpec(static=static, hparams=hparams, **spec_args)
    resolved = {name: getattr(static, name) for name in varying}
    label = _run_label(resolved | {"agent": static.agent}, varying)
    return RunPlan(label=label, spec=spec, sweep=sweep)


def _run_label(combo: Mapping[str, Any], varying: Sequence[str]) -> str:
    """The agent and the static fields that vary between runs (``None`` left out)."""
    parts = [str(combo.get("agent", KEYS["agent"].default))]
    parts += [
        f"{name}={fmt(combo[name])}"
        for name in varying
        if name != "agent" and combo.get(name) is not None
    ]
    return " ".join(parts)


INTRO = """Trains agents; writes config.json, metrics.npz, summary.json and curves.png to
out. Values: ints, floats (1e-3), true/false, strings, null, lists [a,b,c]. Rerunning
the same command resumes an interrupted run, or prints a finished one's summary.

examples:
  python -m experiments.run env=CartPole agent=[ipblr,bdqn,noisynet]
  python -m experiments.run env=Acrobot beta_rule=fixed beta=[0.1,1,100]"""

EXIT_CODES = (
    "exit codes: 0 done, 2 bad input, 3 non-finite loss (checkpoint kept), 4 another "
    "process of a multi-process run lost (checkpoints kept), 130 Ctrl-C, 143 SIGTERM "
    "(the last checkpoint kept: rerun the same command to resume)."
)


def help_text(
    program: str = "experiments.run", keys: Mapping[str, Key] = KEYS, intro=INTRO
) -> str:
    """The keys of ``program`` with each agent's presets, the choices, the limits."""
    shown = {name: _default_text(key) for name, key in keys.items()}
    shown = {name: text for name, text in shown.items() if text}
    keys = {
        name: dataclasses.replace(
            key, help=f"{key.help} One of: {', '.join(CHOICES[name])}."
        )
        if name in CHOICES
        else key
        for name, key in keys.items()
    }
    limits = ", ".join(f"{k} {v}" for k, v in envs.PAPER_MAX_STEPS.items())
    notes = [
        f"episode limits (max_steps_in_episode=null): {limits}; others: the env's own."
    ]
    if program == "experiments.run":
        notes.append(EXIT_CODES)
    notes.append(DEFAULTS_NOTE)
    return args.help_text(program, keys, intro, shown, notes)


DEFAULTS_NOTE = (
    "defaults: a value set here; else the env's tuned value (chosen by the "
    f"reproduction's tuning, {defaults.TUNING_SOURCE}: base seed 0, 3 seeds, 300 "
    "episodes, 4 configurations per agent and env); else the agent's preset ("
    + "; ".join(f"{a}: {src}" for a, src in defaults.PRESET_SOURCES.items())
    + "); else the value shown first."
)


def _default_text(key: Key) -> str:
    """A key's default with each agent's preset and each env's tuned value, if any."""
    presets = [
        f"{agent} {fmt(values[key.name])}"
        for agent, values in defaults.AGENT_PRESETS.items()
        if key.name in values
    ]
    tuned = {}
    for env_id, agents in defaults.TUNED.items():
        for agent, values in agents.items():
            if key.name in values:
                tuned.setdefault(agent, []).append(
                    f"{env_id.split('-')[0]} {fmt(values[key.name])}"
                )
    parts = presets + [
        f"tuned {agent}: {', '.join(envs_)}" for agent, envs_ in tuned.items()
    ]
    return f"{fmt(key.default)} ({'; '.join(parts)})" if parts else ""


def as_tuple(value: Any) -> tuple:
    return value if isinstance(value, tuple) else (value,)
