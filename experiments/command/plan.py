"""From ``key=value`` words to a validated plan: the presets, the runs, their configs.

The keys are :mod:`experiments.command.keys`' (the config classes' fields, each env's
and agent family's own groups among them). Our rule on top: a list on a hyperparameter
is a sweep, the cartesian product of every listed hyperparameter being the ``H`` points
of ONE compiled run; a list on a static key makes one run per combination, each
compiled apart; every other key takes one value. Each run is built by the library's
constructors, which route every value to its owner and check it:
:func:`ipblr_jax.config.make_run_config` (the static config, over the agent family's
presets, ``Family.preset``) and :func:`ipblr_jax.config.default_hparams` (each point).
An env's or an agent's own key applies to that env or agent only, and they refuse it
elsewhere, naming the key and the owner. With a list of agents, such a key applies to
the listed agents that have it (the others run as they are) and is an error only when
none of them has it. Errors are ``ValueError`` with one line that names the key, the
bad value and what is allowed; nothing is written or compiled before the plan is whole.

A run's config (:meth:`RunPlan.config`, as ``config.json`` holds it) reads back
strictly: :meth:`RunPlan.from_config` and :func:`check_config`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments.command.args import fmt, parse_words
from experiments.command.keys import (
    ENV_KEY,
    HPARAM_KEYS,
    KEYS,
    OPTION_KEYS,
    PROCESS_KEYS,
    SPEC_KEYS,
    STATIC_KEYS,
    Options,
    flat_static,
)
from ipblr_jax import config as config_module
from ipblr_jax import envs
from ipblr_jax.config import HParams, StaticConfig, agent_keys, family_of
from ipblr_jax.harness.distributed import Processes
from ipblr_jax.harness.runner import RunSpec

# May change when a run is resumed: the budget, and whether a diverged point stops it.
BUDGET_KEYS = ("steps", "episodes", "nonfinite")
RESULTS = Path("results")
RUN_FIELDS = ("label", "static", "hparams", "sweep", *SPEC_KEYS)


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


CONFIG_FIELDS = ("command", "env_id", "runs")  # a folder's config.json


def check_config(config: Any) -> None:
    """``ValueError`` naming the first field of a folder's saved config (``{"command",
    "env_id", "runs"}``) that is unknown, missing or does not parse."""
    if not isinstance(config, Mapping):
        raise ValueError("the config is not a JSON object")
    unknown = [name for name in config if name not in CONFIG_FIELDS]
    if unknown:
        raise ValueError(f"unknown field {unknown[0]!r}")
    missing = [name for name in CONFIG_FIELDS[1:] if name not in config]
    if missing:
        raise ValueError(f"no field {missing[0]!r}")
    if not isinstance(config["runs"], list) or not config["runs"]:
        raise ValueError("runs must be a non-empty list")
    for i, run in enumerate(config["runs"]):
        try:
            RunPlan.from_config(run)
        except ValueError as error:
            raise ValueError(f"run {i}: {error}") from None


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
        family_of(agent)  # an unknown agent fails here, before any run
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
    # A key of another listed agent's that this one lacks is left to that agent.
    others = {name for other in listed if other != agent for name in agent_keys(other)}
    theirs = others - set(agent_keys(agent))
    given = {k: v for k, v in combo.items() if k != "agent" and k not in theirs}
    given_hp = {k: values[k] for k in HPARAM_KEYS if k in values and k not in theirs}
    preset = family_of(agent).preset(env_id)
    static, traced = config_module.make_run_config(
        env_id, agent, **{**preset, **given, **given_hp}
    )
    defaults = config_module.default_hparams(agent).flat()
    grid = {name: as_tuple(traced.get(name, value)) for name, value in defaults.items()}
    sweep = {name: tuple(map(float, v)) for name, v in grid.items() if len(v) > 1}
    hparams = tuple(
        config_module.default_hparams(
            agent, **dict(zip(grid, map(float, point), strict=True))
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


def as_tuple(value: Any) -> tuple:
    return value if isinstance(value, tuple) else (value,)
