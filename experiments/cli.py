"""Command-line parsing and validation: ``key=value`` words into a validated plan.

A plan is one or more *runs*; each run is one compiled sweep, a ``RunSpec``: one
``StaticConfig``, a tuple of ``H`` ``HParams`` points and the budget. A list on a
hyperparameter (``beta=[0.1,1]``) is a sweep: the cartesian product of every listed
hyperparameter is the ``H`` points of ONE run. A list on a static field (``agent``,
``feature_dim``, ...) makes one run per combination, each compiled apart. Every key of
the run itself (``env``, ``seeds``, ``steps``, ``out``, ...) takes a single value.

Everything is checked here, before any output exists or anything is compiled; errors are
``ValueError`` with a one-line message that names the key, the bad value and what is
allowed. :func:`parse_plan` serves ``experiments.run``; :func:`plan_benchmark` serves
``experiments.bench`` (one run, no output folder).
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from experiments import presets
from ipblr_jax import envs
from ipblr_jax.config import (
    ACTIVATIONS,
    AGENTS,
    BETA_RULES,
    BLR_AGENTS,
    PRIORS,
    HParams,
    StaticConfig,
)
from ipblr_jax.runner import RunSpec

RUN, STATIC, HPARAM = "run", "static", "hparam"
BUDGET_KEYS = ("steps", "episodes")  # may change when a run is resumed
RESULTS = Path("results")


@dataclasses.dataclass(frozen=True)
class Key:
    """One command-line key: its group, its type and a line of help."""

    name: str
    group: str  # RUN (one value), STATIC (a list: one run each), HPARAM (a list: sweep)
    type: type
    help: str
    choices: tuple[str, ...] = ()


_KEYS = (
    Key(
        "env",
        RUN,
        str,
        "CartPole, MountainCar, Acrobot, or a discrete gymnax id",
    ),
    Key("seeds", RUN, int, "seeds per hyperparameter point (>= 1)"),
    Key("seed", RUN, int, "base seed; seed i uses fold_in(key(seed), i)"),
    Key("steps", RUN, int, "env-step budget per seed, warm-up included"),
    Key(
        "episodes",
        RUN,
        int,
        "stop when every seed has this many (0: no limit)",
    ),
    Key("eval_every", RUN, int, "greedy evaluation every this many env steps"),
    Key("chunk_blocks", RUN, int, "BLR blocks per jitted chunk (a checkpoint each)"),
    Key("out", RUN, str, "output folder"),
    Key("resume", RUN, bool, "resume from out's checkpoint if there is one"),
    Key("overwrite", RUN, bool, "replace a finished run in out"),
    Key("agent", STATIC, str, "the agent", AGENTS),
    Key("max_steps_in_episode", STATIC, int, "episode time limit (truncation)"),
    Key("prior", STATIC, str, "BLR prior mean (ipblr, bdqn)", PRIORS),
    Key("beta_rule", STATIC, str, "noise precision rule (ipblr, bdqn)", BETA_RULES),
    Key("hidden", STATIC, int, "torso hidden width"),
    Key("feature_dim", STATIC, int, "D, the torso's output width"),
    Key("activation", STATIC, str, "the torso's last activation", ACTIVATIONS),
    Key("buffer_size", STATIC, int, "replay buffer capacity"),
    Key("batch_size", STATIC, int, "minibatch of the per-step Adam update"),
    Key("blr_size", STATIC, int, "M, the BLR training set"),
    Key("num_iters", STATIC, int, "Algorithm 2 iterations (>= 0)"),
    Key("blr_every", STATIC, int, "env steps between BLR updates"),
    Key("warmup", STATIC, int, "env steps filling the buffer before learning"),
    Key("eval_episodes", STATIC, int, "greedy episodes per evaluation"),
    Key("noisy_sigma_0", STATIC, float, "NoisyNet's sigma_0"),
    Key("beta_min", STATIC, float, "Algorithm 2's lower clip for beta"),
    Key("beta_max", STATIC, float, "Algorithm 2's upper clip for beta"),
    Key("lr", HPARAM, float, "Adam learning rate (> 0)"),
    Key("gamma", HPARAM, float, "discount, in [0, 1]"),
    Key("sigma", HPARAM, float, "BLR prior standard deviation (> 0)"),
    Key("beta", HPARAM, float, "initial (or fixed) noise precision (> 0)"),
    Key("eps_start", HPARAM, float, "dqn: initial epsilon, in [0, 1]"),
    Key("eps_end", HPARAM, float, "dqn: final epsilon, in [0, 1]"),
    Key("eps_decay_steps", HPARAM, float, "dqn: steps of the linear epsilon decay"),
)
KEYS: dict[str, Key] = {key.name: key for key in _KEYS}
STATIC_KEYS = tuple(k.name for k in _KEYS if k.group == STATIC)
HPARAM_KEYS = tuple(k.name for k in _KEYS if k.group == HPARAM)
OUTPUT_KEYS = ("out", "resume", "overwrite")

# The key table must cover both configs exactly (a new field needs a key and help).
assert set(STATIC_KEYS) == {f.name for f in dataclasses.fields(StaticConfig)} - {
    "env_id"
}
assert set(HPARAM_KEYS) == set(HParams._fields)

RUN_DEFAULTS = dict(
    env="CartPole",
    seeds=presets.PAPER_SEEDS,
    seed=0,
    eval_every=10_000,
    chunk_blocks=5,
    resume=True,
    overwrite=False,
)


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

    @property
    def spec_args(self) -> dict[str, int]:
        names = ("seeds", "seed", "steps", "episodes", "eval_every", "chunk_blocks")
        return {name: getattr(self.spec, name) for name in names}

    def point_labels(self) -> list[str]:
        """One label per hyperparameter point: the run's label and the swept values."""
        labels = []
        for hp in self.hparams:
            swept = " ".join(f"{name}={_fmt(getattr(hp, name))}" for name in self.sweep)
            labels.append(f"{self.label} {swept}".strip())
        return labels

    def config(self) -> dict[str, Any]:
        """The resolved config as plain JSON values."""
        return {
            "label": self.label,
            "static": dataclasses.asdict(self.static),
            "hparams": [hp._asdict() for hp in self.hparams],
            "sweep": {name: list(values) for name, values in self.sweep.items()},
            **self.spec_args,
        }


@dataclasses.dataclass(frozen=True)
class Plan:
    """Everything one command does: its runs and its output folder."""

    runs: tuple[RunPlan, ...]
    env_id: str
    out: Path
    resume: bool
    overwrite: bool

    def config(self) -> dict[str, Any]:
        return {"env_id": self.env_id, "runs": [run.config() for run in self.runs]}

    def config_hash(self) -> str:
        return config_hash(self.config())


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
    agents = "+".join(dict.fromkeys(run.static.agent for run in runs))
    config = {"env_id": env_id, "runs": [run.config() for run in runs]}
    default_out = RESULTS / f"{env_id}-{agents}-{config_hash(config)}"
    out = Path(values.get("out", default_out))
    check_writable(out)
    return Plan(
        runs=runs,
        env_id=env_id,
        out=out,
        resume=values.get("resume", RUN_DEFAULTS["resume"]),
        overwrite=values.get("overwrite", RUN_DEFAULTS["overwrite"]),
    )


def plan_benchmark(argv: Sequence[str]) -> RunPlan:
    """Parse the same keys (less ``out``, ``resume``, ``overwrite``) into ONE run.

    Lists on hyperparameters make a sweep; a list on a static field is an error here,
    since a benchmark times one compiled call.
    """
    keys = {name: key for name, key in KEYS.items() if name not in OUTPUT_KEYS}
    values = parse_words(argv, keys)
    for name in STATIC_KEYS:
        if isinstance(values.get(name), tuple) and len(values[name]) > 1:
            raise ValueError(
                f"{name} takes one value in a benchmark (one compiled call), got a list"
            )
    _, runs = build_runs(values)
    return runs[0]


def parse_words(argv: Sequence[str], keys: Mapping[str, Key]) -> dict[str, Any]:
    """``key=value`` words into typed values; a list becomes a tuple."""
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
        key = keys[name]
        if text.strip().startswith("["):
            items = _split_list(name, text)
            if key.group == RUN:
                raise ValueError(
                    f"{name} takes one value, not a list {text}; lists are allowed on "
                    "hyperparameters (a sweep) and static fields (one run each)"
                )
            values[name] = tuple(dict.fromkeys(_convert(key, item) for item in items))
        else:
            values[name] = _convert(key, text)
    return values


def build_runs(values: Mapping[str, Any]) -> tuple[str, tuple[RunPlan, ...]]:
    """The env id and the validated runs of parsed ``values``."""
    env_id = envs.resolve_env_id(values.get("env", RUN_DEFAULTS["env"]))
    envs.make_env(
        env_id, envs.default_max_steps(env_id)
    )  # continuous actions fail here
    seeds = values.get("seeds", RUN_DEFAULTS["seeds"])
    seed = values.get("seed", RUN_DEFAULTS["seed"])
    if seeds < 1:
        raise ValueError(f"seeds must be an integer >= 1, got {seeds}")
    if seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed}")
    for name, low in (("steps", 1), ("episodes", 0)):
        if values.get(name, low) < low:
            raise ValueError(f"{name} must be an integer >= {low}, got {values[name]}")
    for name in ("eval_every", "chunk_blocks"):
        if values.get(name, 1) < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {values[name]}")
    static_lists = {
        name: _as_tuple(values.get(name)) for name in STATIC_KEYS if name in values
    }
    agents = static_lists.get("agent", ("ipblr",))
    for name in ("prior", "beta_rule"):
        if name in values and not any(agent in BLR_AGENTS for agent in agents):
            raise ValueError(
                f"{name} applies to {' and '.join(BLR_AGENTS)} only, "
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
            run = _build_run(env_id, combo, values, seeds, seed, varying)
        except ValueError as error:
            prefix = f"{_run_label(combo, varying)}: " if len(combos) > 1 else ""
            raise ValueError(f"{prefix}{error}") from None
        key = json.dumps(comparable(run.config()) | {"label": None}, sort_keys=True)
        runs.setdefault(key, run)  # e.g. agent=[ipblr,dqn] prior=[...]: dqn once
    return env_id, tuple(runs.values())


def check_writable(out: Path) -> None:
    """``ValueError`` unless ``out`` is a writable folder or can be created as one."""
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"out {str(out)!r} exists and is not a folder")
        if not os.access(out, os.W_OK | os.X_OK):
            raise ValueError(f"out {str(out)!r} is not writable")
        return
    parent = out.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir():
        raise ValueError(
            f"cannot create out {str(out)!r}: {str(parent)!r} is not a folder"
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(
            f"cannot create out {str(out)!r}: {str(parent)!r} is not writable"
        )


def help_text() -> str:
    """Every key with its default and its meaning."""
    lines = [
        "usage: python -m experiments.run key=value ...",
        "",
        "Trains agents; writes config.json, metrics.npz, summary.json, curves.png to",
        "out. Values: ints, floats (1e-3), true/false, strings, lists [a,b,c]. A list",
        "on a hyperparameter is a sweep, all points in ONE compiled call; a list on a",
        "static field makes one run per combination (each compiled apart), all in the",
        "same out. Rerunning the same command resumes an interrupted run from its last",
        "checkpoint, or prints the summary of a finished one.",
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
        for key in _KEYS:
            if key.group != group:
                continue
            default = _default_text(key.name)
            meaning = key.help + (f": {', '.join(key.choices)}" if key.choices else "")
            setting = f"{key.name}={default}"
            if len(setting) <= 28:
                lines.append(f"  {setting:28s}  {meaning}")
            else:  # a long default: the meaning on a line of its own
                lines += [f"  {setting}", f"  {'':28s}  {meaning}"]
    lines += [
        "",
        "exit codes: 0 done, 2 bad input, 3 non-finite loss (checkpoint kept),",
        "130 interrupted (checkpoint kept; rerun the same command to resume).",
    ]
    return "\n".join(lines)


def _default_text(name: str) -> str:
    special = {
        "steps": "episodes*max_steps_in_episode",
        "episodes": f"{presets.PAPER_EPISODES} (0 if only steps is given)",
        "out": "results/<env>-<agent>-<hash>",
        "max_steps_in_episode": "the env's (CartPole 1000, Acrobot 500)",
        "prior": "the agent's (ipblr informative, bdqn zero)",
        "beta_rule": "the agent's (ipblr paper, bdqn fixed)",
    }
    if name in special:
        return special[name]
    if name in RUN_DEFAULTS:
        return _fmt(RUN_DEFAULTS[name])
    if name == "agent":
        return "ipblr"
    per_agent = {agent: _agent_default(name, agent) for agent in AGENTS}
    base = per_agent["ipblr"]
    others = [f"{a} {_fmt(v)}" for a, v in per_agent.items() if v != base]
    return _fmt(base) + (f" ({', '.join(others)})" if others else "")


def _agent_default(name: str, agent: str) -> Any:
    """``presets.defaults(agent)``, else the config classes' own default."""
    defaults = presets.defaults(agent)
    if name in defaults:
        return defaults[name]
    if name in HParams._fields:
        return HParams._field_defaults[name]
    return {f.name: f.default for f in dataclasses.fields(StaticConfig)}[name]


def _build_run(
    env_id: str,
    combo: Mapping[str, Any],
    values: Mapping[str, Any],
    seeds: int,
    seed: int,
    varying: Sequence[str],
) -> RunPlan:
    agent = combo.get("agent", "ipblr")
    static_args: dict[str, Any] = {}
    for name in STATIC_KEYS:
        if name in combo:
            static_args[name] = combo[name]
        elif name == "max_steps_in_episode":
            static_args[name] = envs.default_max_steps(env_id)
        elif name not in ("prior", "beta_rule"):
            static_args[name] = _agent_default(name, agent)
    static = StaticConfig(env_id=env_id, **static_args)

    hparam_options = {
        name: _as_tuple(values[name])
        if name in values
        else (_agent_default(name, agent),)
        for name in HPARAM_KEYS
    }
    sweep = {
        name: tuple(map(float, v)) for name, v in hparam_options.items() if len(v) > 1
    }
    hparams = tuple(
        HParams(*(float(v) for v in point))
        for point in itertools.product(*hparam_options.values())
    )
    for hp in hparams:
        hp.validate()

    episodes = values.get("episodes")
    steps = values.get("steps")
    if episodes is None:
        episodes = 0 if steps is not None else presets.PAPER_EPISODES
    if steps is None:
        steps = episodes * static.max_steps_in_episode
    spec = RunSpec(
        static=static,
        hparams=hparams,
        seeds=seeds,
        seed=seed,
        steps=steps,
        episodes=episodes,
        eval_every=values.get("eval_every", RUN_DEFAULTS["eval_every"]),
        chunk_blocks=values.get("chunk_blocks", RUN_DEFAULTS["chunk_blocks"]),
    )
    resolved = {name: getattr(static, name) for name in varying}
    return RunPlan(
        label=_run_label(resolved | {"agent": agent}, varying), spec=spec, sweep=sweep
    )


def _run_label(combo: Mapping[str, Any], varying: Sequence[str]) -> str:
    """The agent and the static fields that vary between runs (``None`` left out)."""
    parts = [str(combo.get("agent", "ipblr"))]
    parts += [
        f"{name}={_fmt(combo[name])}"
        for name in varying
        if name != "agent" and combo.get(name) is not None
    ]
    return " ".join(parts)


def _split_list(name: str, text: str) -> list[str]:
    text = text.strip()
    if not text.endswith("]"):
        raise ValueError(f"{name}: a list must look like [a,b,c], got {text!r}")
    items = [item.strip() for item in text[1:-1].split(",")]
    if not items or any(not item for item in items):
        raise ValueError(
            f"{name}: a list needs values separated by commas, got {text!r}"
        )
    if any(item.startswith("[") for item in items):
        raise ValueError(f"{name}: nested lists are not allowed, got {text!r}")
    return items


def _convert(key: Key, text: str) -> Any:
    text = text.strip()
    if not text:
        raise ValueError(f"{key.name} has no value")
    if key.type is bool:
        lowered = text.lower()
        if lowered in ("true", "yes", "1"):
            return True
        if lowered in ("false", "no", "0"):
            return False
        raise ValueError(f"{key.name} must be true or false, got {text!r}")
    if key.type is int:
        try:
            return int(text)
        except ValueError:
            pass
        try:
            number = float(text)  # 1e5 is an integer too, 1.5 is not
        except ValueError:
            number = math.nan
        if math.isfinite(number) and number == int(number):
            return int(number)
        raise ValueError(f"{key.name} must be an integer, got {text!r}")
    if key.type is float:
        try:
            number = float(text)
        except ValueError:
            raise ValueError(f"{key.name} must be a number, got {text!r}") from None
        if not math.isfinite(number):
            raise ValueError(f"{key.name} must be a finite number, got {text!r}")
        return number
    if key.choices and text not in key.choices:
        close = difflib.get_close_matches(text, key.choices, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"{key.name} must be one of {', '.join(key.choices)}, got {text!r}{hint}"
        )
    return text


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
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."
