"""From ``key=value`` words to a validated plan: the keys, the presets, the runs.

The keys are the fields of the config dataclasses, which are the one source of every
default and of the help text (their ``Attributes:`` docs): :class:`Options` (where the
command writes), :class:`ipblr_jax.runner.RunSpec` (seeds and budget),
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
import difflib
import hashlib
import itertools
import json
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml
from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException, ValidationError

from ipblr_jax import config as config_module
from ipblr_jax import envs
from ipblr_jax.config import AGENT_HEAD, HParams, StaticConfig, field_docs
from ipblr_jax.runner import RunSpec

RUN, STATIC, HPARAM = "run", "static", "hparam"
BUDGET_KEYS = ("steps", "episodes")  # may change when a run is resumed
RESULTS = Path("results")

# The values the paper leaves open, where an agent's differ from HParams' defaults
# (which are ipblr's); chosen by the sweeps in the README.
AGENT_PRESETS: dict[str, dict[str, float]] = {"bdqn": {"sigma": 0.1, "beta": 100.0}}

CHOICES = {
    "agent": config_module.AGENTS,
    "prior": config_module.PRIORS,
    "beta_rule": config_module.BETA_RULES,
    "activation": tuple(config_module.ACTIVATIONS),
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


@dataclasses.dataclass(frozen=True)
class Key:
    """One command-line key: a field of a config dataclass."""

    name: str
    group: str  # RUN (one value), STATIC (a list: one run each), HPARAM (a sweep)
    type: type  # int, float, bool or str
    default: Any
    help: str


def _keys(cls, group: str, skip: Sequence[str] = (), rename=None) -> list[Key]:
    hints = typing.get_type_hints(cls, vars(config_module))
    docs = field_docs(cls)
    defaults = (
        cls._field_defaults
        if hasattr(cls, "_field_defaults")
        else {f.name: f.default for f in dataclasses.fields(cls)}
    )
    keys = []
    for name, hint in hints.items():
        if name in skip:
            continue
        kinds = typing.get_args(hint) or (hint,)
        kind = next(t for t in (bool, int, float, str) if t in kinds)
        keys.append(
            Key((rename or {}).get(name, name), group, kind, defaults[name], docs[name])
        )
    return keys


_ALL_KEYS = (
    [k for k in _keys(StaticConfig, RUN, rename={"env_id": "env"}) if k.name == "env"]
    + _keys(RunSpec, RUN, skip=("static", "hparams"))
    + _keys(Options, RUN)
    + _keys(StaticConfig, STATIC, skip=("env_id",))
    + _keys(HParams, HPARAM)
)
KEYS: dict[str, Key] = {key.name: key for key in _ALL_KEYS}
STATIC_KEYS = tuple(k.name for k in _ALL_KEYS if k.group == STATIC)
HPARAM_KEYS = tuple(k.name for k in _ALL_KEYS if k.group == HPARAM)
OPTION_KEYS = tuple(f.name for f in dataclasses.fields(Options))
SPEC_KEYS = tuple(k.name for k in _keys(RunSpec, RUN, skip=("static", "hparams")))


class HelpRequested(Exception):
    """``--help`` or ``-h`` was given."""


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
            swept = " ".join(f"{name}={_fmt(getattr(hp, name))}" for name in self.sweep)
            labels.append(f"{self.label} {swept}".strip())
        return labels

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


def describe_difference(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    """The first few keys on which two configs differ, as ``key: old -> new``."""
    diffs: list[str] = []

    def walk(a: Any, b: Any, path: str) -> None:
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for key in sorted(set(a) | set(b)):
                walk(a.get(key), b.get(key), f"{path}.{key}" if path else str(key))
        elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                walk(x, y, f"{path}[{i}]")
        elif a != b:
            diffs.append(f"{path}: {_short(a)} -> {_short(b)}")

    walk(old, new, "")
    shown = ", ".join(diffs[:3])
    return shown + (f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else "")


def parse_plan(argv: Sequence[str]) -> Plan:
    """Parse and validate ``key=value`` words into a :class:`Plan`.

    Raises:
        HelpRequested: on ``--help`` or ``-h``.
        ValueError: with a one-line message, on any bad input.
    """
    values = parse_words(argv, KEYS)
    env_id, runs = build_runs(values)
    options = Options(**{k: values[k] for k in OPTION_KEYS if k in values})
    agents = "+".join(dict.fromkeys(run.static.agent for run in runs))
    config = {"env_id": env_id, "runs": [run.config() for run in runs]}
    default_out = RESULTS / f"{env_id}-{agents}-{config_hash(config)}"
    out = Path(options.out) if options.out is not None else default_out
    return Plan(runs=runs, env_id=env_id, out=out, options=options)


def parse_words(argv: Sequence[str], keys: Mapping[str, Key]) -> dict[str, Any]:
    """``key=value`` words into values of each key's type; a list becomes a tuple."""
    if any(word in ("-h", "--help") for word in argv):
        raise HelpRequested
    values: dict[str, Any] = {}
    for word in argv:
        name, sep, text = word.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(
                f"expected key=value, got {word!r} (run with --help for keys)"
            )
        if name not in keys:
            raise ValueError(_unknown_key(name, keys))
        if name in values:
            raise ValueError(f"{name} is given twice")
        values[name] = _typed(keys[name], text)
    return values


def _typed(key: Key, text: str) -> Any:
    """One key's value: OmegaConf reads and converts it; our checks come on top."""
    name = key.name
    try:
        parsed = OmegaConf.from_dotlist([f"v={text}"])
        value = OmegaConf.to_container(parsed, resolve=True)["v"]
    except (OmegaConfBaseException, ValueError, yaml.YAMLError) as error:
        raise ValueError(
            f"{name}: cannot read {text!r} ({_first_line(error)})"
        ) from None
    items = value if isinstance(value, list) else [value]
    if isinstance(value, list):
        if key.group == RUN:
            raise ValueError(
                f"{name} takes one value, not a list {text}; lists are allowed on "
                "hyperparameters (a sweep) and static fields (one run each)"
            )
        if not items or any(isinstance(item, (list, dict)) for item in items):
            raise ValueError(f"{name}: a list must look like [a,b,c], got {text!r}")
    schema = dataclasses.make_dataclass("Value", [("v", key.type | None)])
    kind = {int: "an integer", float: "a number", bool: "true or false", str: "text"}
    converted = []
    for item in items:
        if key.type is int and isinstance(item, float) and item.is_integer():
            item = int(item)  # 1e5 is an integer too, 1.5 is not
        try:
            merged = OmegaConf.merge(schema, {"v": item})
            item = OmegaConf.to_container(merged)["v"]
        except ValidationError:
            shown = str(item) if isinstance(value, list) else text.strip()
            raise ValueError(
                f"{name} must be {kind[key.type]}, got {shown!r}"
            ) from None
        if item is None and key.default is not None:
            raise ValueError(f"{name} has no value")
        if key.type is float and item is not None and not abs(item) < float("inf"):
            raise ValueError(f"{name} must be a finite number, got {text.strip()!r}")
        converted.append(item)
    unique = tuple(dict.fromkeys(converted))
    return unique if isinstance(value, list) else unique[0]


def build_runs(values: Mapping[str, Any]) -> tuple[str, tuple[RunPlan, ...]]:
    """The env id and the validated runs of parsed ``values``."""
    env_id = envs.resolve_env_id(values.get("env", KEYS["env"].default))
    envs.make_env(env_id, envs.default_max_steps(env_id))  # continuous actions fail
    static_lists = {
        name: _as_tuple(values[name]) for name in STATIC_KEYS if name in values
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
    static = StaticConfig(env_id=env_id, **combo)
    preset = AGENT_PRESETS.get(static.agent, {})
    options = {
        name: _as_tuple(values.get(name, preset.get(name, KEYS[name].default)))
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
        f"{name}={_fmt(combo[name])}"
        for name in varying
        if name != "agent" and combo.get(name) is not None
    ]
    return " ".join(parts)


def help_text(program: str = "experiments.run", keys: Mapping[str, Key] = KEYS) -> str:
    """Every key with its default and its meaning, from the config classes."""
    lines = [
        f"usage: python -m {program} key=value ...",
        "",
        "Trains agents; writes config.json, metrics.npz, summary.json, curves.png to",
        "out. Values: ints, floats (1e-3), true/false, strings, null, lists [a,b,c]. A",
        "list on a hyperparameter is a sweep, all points in ONE compiled call; a list",
        "on a static field makes one run per combination (each compiled apart), all in",
        "the same out. Rerunning the same command resumes an interrupted run from its",
        "last checkpoint, or prints the summary of a finished one.",
        "",
        "examples:",
        "  python -m experiments.run env=CartPole agent=[ipblr,bdqn,noisynet]",
        "  python -m experiments.run env=Acrobot beta_rule=fixed beta=[0.1,1,100]",
    ]
    titles = {
        RUN: "run keys (one value each)",
        STATIC: "static fields (compiled in; a list makes one run per combination)",
        HPARAM: "hyperparameters (traced; a list makes a sweep in one compiled call)",
    }
    for group, title in titles.items():
        lines += ["", f"{title}:"]
        for key in keys.values():
            if key.group != group:
                continue
            meaning = key.help
            if key.name in CHOICES:
                meaning += f" One of: {', '.join(CHOICES[key.name])}."
            setting = f"{key.name}={_default_text(key)}"
            if len(setting) <= 28:
                lines.append(f"  {setting:28s}  {meaning}")
            else:  # a long default: the meaning on a line of its own
                lines += [f"  {setting}", f"  {'':28s}  {meaning}"]
    lines += [
        "",
        "episode limits (max_steps_in_episode=null): "
        + ", ".join(f"{k} {v}" for k, v in envs.PAPER_MAX_STEPS.items())
        + "; other envs their own.",
        "",
        "exit codes: 0 done, 2 bad input, 3 non-finite loss (checkpoint kept),",
        "130 interrupted (143 on SIGTERM; the last checkpoint kept: rerun the same",
        "command to resume).",
    ]
    return "\n".join(lines)


def _default_text(key: Key) -> str:
    if key.group != HPARAM:
        return _fmt(key.default)
    others = [
        f"{agent} {_fmt(preset[key.name])}"
        for agent, preset in AGENT_PRESETS.items()
        if key.name in preset
    ]
    return _fmt(key.default) + (f" ({', '.join(others)})" if others else "")


# Names a newcomer may try first, from other libraries and the paper's symbols.
_SYNONYMS = {
    "learning_rate": "lr",
    "discount": "gamma",
    "env_id": "env",
    "num_seeds": "seeds",
    "total_steps": "steps",
    "num_episodes": "episodes",
    "D": "feature_dim",
    "M": "blr_size",
    "output": "out",
}


def _unknown_key(name: str, keys: Mapping[str, Key]) -> str:
    close = difflib.get_close_matches(name, list(keys), n=1, cutoff=0.6)
    if not close and _SYNONYMS.get(name) in keys:
        close = [_SYNONYMS[name]]
    if close:
        return (
            f"unknown key {name!r}; did you mean {close[0]!r}? (--help lists every key)"
        )
    return f"unknown key {name!r}; allowed: {', '.join(keys)}"


def _as_tuple(value: Any) -> tuple:
    return value if isinstance(value, tuple) else (value,)


def _fmt(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__
