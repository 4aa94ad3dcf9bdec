"""Two checkouts' numbers, bit for bit: the same small runs in each, every array
compared.

    python -m experiments.tools.bits_compare --before BEFORE --after AFTER
        [--work DIR] [--agents ipblr,bdqn,...] [--envs CartPole,DeepSea] [--reuse]
        [--out FILE] [--devices 2] [--list]

``BEFORE`` and ``AFTER`` are two checkouts of this repository (``git worktree add``).
For each env (CartPole, and DeepSea at size 10) and each agent (``--agents``, else
``ipblr_jax.agents.FAMILIES`` of ``AFTER``) it runs ``python -m experiments.run`` once
in each checkout, ``BEFORE`` then ``AFTER``, one run at a time; then ipblr and
noisynet on CartPole with ``draw=episode`` (:data:`VARIANTS`: the loop's held
``episode_key``, which no default run has). Each run is small (a warm-up of 128 steps,
then two refits 500 steps apart for ipblr and bdqn, one block of 2,000 steps for the
others; 2 seeds at base seed 0, on ``--devices`` host devices), with every option
that matters given explicitly (:func:`run_words`), so that both checkouts run the same
config whatever defaults their command applies; ``keep_buffer=true`` keeps the whole
final checkpoint. ``--list`` prints the command lines and runs nothing.

Each run is its own process with the checkout as its working directory and first on
``PYTHONPATH``, and fails unless ``ipblr_jax`` and ``experiments`` are imported from
that checkout (the project is installed in editable mode from one of them). The runs
go in ``DIR/before/<run>`` and ``DIR/after/<run>`` (``DIR``: a new temporary folder,
kept), each with its output beside it in ``<run>.log``; ``--reuse`` keeps a run whose
folder holds the finished files of the same command, so that a rerun of only the
comparison is quick (delete ``DIR/after`` to run ``AFTER`` again against the same
``BEFORE`` runs).

Then, per run, it compares every array of ``metrics.npz`` and of ``checkpoint.npz``
(:func:`compare_arrays`: by name, equal when dtype, shape and bytes are, any NaN equal
to any NaN), the run's config (``config.json``, its command's ``out`` aside, and the
checkpoint's copy) and the numbers of ``summary.json`` (timings, the machine and
``out`` aside). An array only in ``BEFORE`` whose bits are those of an array only in
``AFTER`` is *moved* (``name -> name``), else *removed*; what is left only in ``AFTER``
is *added*. The checkpoint's wall times (``seconds``), its hash and its config string
are not arrays of the computation and are left out.

It prints one markdown row per run (arrays compared, equal, differ, removed, added,
moved; the config and the summary), then the names that differ, and the removed,
moved and added ones, each once with the runs it occurs in. ``--out FILE`` also
writes that markdown to ``FILE``. Exit codes: 0 every compared array, the configs and
the summaries' numbers equal; 1 something differs; 2 bad input; 3 a run failed.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments import DEVICE_COUNT_FLAG

ENVS = ("CartPole", "DeepSea")
WARMUP = 128  # at least every batch size below (bootdqn's 128 on DeepSea)
BLOCK_STEPS = 2000  # a block of an agent that never refits (BEFORE's rule)
BLR_EVERY = 500  # ipblr and bdqn refit every 500 steps: two refits

RUN = {
    "seeds": "2",
    "seed": "0",
    "first_seed": "0",
    "episodes": "0",
    "solve_return": "null",
    "eval_every": "1000",
    "eval_episodes": "2",
    "chunk_blocks": "1",
    "nonfinite": "stop",
    "keep_buffer": "true",
}
ENV_WORDS = {
    "CartPole": {"env": "CartPole", "max_steps_in_episode": "1000"},
    "DeepSea": {
        "env": "DeepSea",
        "size": "10",
        "max_steps_in_episode": "10",
        "mapping": "seed",
        "stochastic": "false",
    },
}
NETWORK = {
    "hidden": "50",
    "feature_dim": "256",
    "activation": "tanh",
    "batch_size": "64",
    "target_period": "null",
    "lr": "3e-4",
    "gamma": "0.99",
}
BLR = {
    "blr_size": "500",
    "num_iters": "20",
    "blr_every": str(BLR_EVERY),
    "beta_min": "1e-6",
    "beta_max": "1e8",
    "draw": "step",
    "targets": "mean",
    "beta_prior_nu": "0",
    "beta_prior_s0": "1",
}
# Each agent's own options, at the values the command gives them on CartPole today
# (the tuned ones, else the presets, else the families' defaults).
AGENT_WORDS = {
    "ipblr": {"prior": "informative", "beta_rule": "paper", "sigma": "3", "beta": "1"}
    | BLR,
    "bdqn": {"prior": "zero", "beta_rule": "fixed", "sigma": "0.1", "beta": "100"}
    | BLR,
    "noisynet": {"noisy_sigma_0": "0.5", "draw": "step"},
    "dqn": {"eps_start": "1", "eps_end": "0.01", "eps_decay_steps": "5000"},
    "bootdqn": {
        "lr": "1e-3",
        # 5 members, not 20: the same code at a quarter of the run (over a minute)
        "ensemble_size": "5",
        "mask_prob": "1",
        "prior_cache": "true",
        "prior_scale": "3",
    },
    "su": {
        "lr": "1e-3",
        "feature_dim": "64",
        "target_period": "500",
        "mean": "sgd",
        "prior": "informative",
        "policy_samples": "20",
        "sgd_steps": "1",
        "prior_precision": "1",
        "noise_variance": "1",
        "policy_scale": "0.01",
    },
}
# The command's presets on DeepSea (experiments.command.defaults.ENV_PRESETS).
ENV_AGENT_WORDS = {
    ("DeepSea", "bootdqn"): {
        "hidden": "50",
        "feature_dim": "50",
        "activation": "relu",
        "batch_size": "128",
        "target_period": "4",
        "prior_cache": "false",
    },
    ("DeepSea", "su"): {
        "hidden": "20",
        "feature_dim": "20",
        "activation": "relu",
        "batch_size": "100",
        "target_period": "null",
    },
}

METRICS, CHECKPOINT = "metrics.npz", "checkpoint.npz"
CONFIG, SUMMARY = "config.json", "summary.json"
FINISHED = (CONFIG, SUMMARY, METRICS, CHECKPOINT)
NOT_COMPUTED = ("seconds", "__sha256__", "config")  # the checkpoint's other entries
SUMMARY_SKIPPED = ("out", "machine", "steps_per_s", "compile_s", "run_s")
RUN_TIMEOUT_S = 600

# The run, in a checkout: refuse another copy of the packages, then the command.
LAUNCH = """\
import importlib.util, pathlib, runpy, sys
root = pathlib.Path(sys.argv[1]).resolve()
for name in ("ipblr_jax", "experiments"):
    origin = pathlib.Path(importlib.util.find_spec(name).origin).resolve()
    if root not in origin.parents:
        sys.exit(f"bits_compare: {name} is {origin}, not under {root}")
sys.argv = ["experiments.run", *sys.argv[2:]]
runpy.run_module("experiments.run", run_name="__main__", alter_sys=True)
"""
LIST_AGENTS = """\
import json, pathlib, sys
import ipblr_jax
from ipblr_jax.agents import FAMILIES
root = pathlib.Path(sys.argv[1]).resolve()
if root not in pathlib.Path(ipblr_jax.__file__).resolve().parents:
    sys.exit(f"bits_compare: ipblr_jax is {ipblr_jax.__file__}, not under {root}")
print(json.dumps(list(FAMILIES)))
"""


@dataclasses.dataclass(frozen=True)
class Difference:
    """An array in both whose bits differ: why, and the largest absolute difference
    (None where the shapes differ or the values are not numbers)."""

    name: str
    reason: str
    max_abs_diff: float | None


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Two sets of named arrays, compared by name (``equal``, ``differ``), and the
    names in one only: ``moved`` (the same bits under a new name), else ``removed``
    (only before) or ``added`` (only after)."""

    equal: tuple[str, ...] = ()
    differ: tuple[Difference, ...] = ()
    removed: tuple[str, ...] = ()
    added: tuple[str, ...] = ()
    moved: tuple[tuple[str, str], ...] = ()

    @property
    def compared(self) -> int:
        return len(self.equal) + len(self.differ)

    def prefixed(self, prefix: str) -> Comparison:
        return Comparison(
            equal=tuple(prefix + n for n in self.equal),
            differ=tuple(
                dataclasses.replace(d, name=prefix + d.name) for d in self.differ
            ),
            removed=tuple(prefix + n for n in self.removed),
            added=tuple(prefix + n for n in self.added),
            moved=tuple((prefix + a, prefix + b) for a, b in self.moved),
        )

    def __add__(self, other: Comparison) -> Comparison:
        return Comparison(
            *(
                getattr(self, f.name) + getattr(other, f.name)
                for f in dataclasses.fields(self)
            )
        )


def canonical_bytes(array: np.ndarray) -> bytes:
    """The array's bytes, every NaN made the one NaN (its sign and payload aside)."""
    if np.issubdtype(array.dtype, np.inexact):
        array = np.where(np.isnan(array), np.array(np.nan, array.dtype), array)
    return np.ascontiguousarray(array).tobytes()


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    """dtype, shape and bytes equal (any NaN equal to any NaN; -0.0 is not 0.0)."""
    return (
        a.dtype == b.dtype
        and a.shape == b.shape
        and canonical_bytes(a) == canonical_bytes(b)
    )


def max_abs_diff(a: np.ndarray, b: np.ndarray) -> float | None:
    """max |a - b| in float64 (a NaN on one side only: inf); None for other shapes
    or values that are not numbers."""
    if a.shape != b.shape or not {a.dtype.kind, b.dtype.kind} <= set("biufc"):
        return None
    if a.size == 0:
        return 0.0
    x, y = a.astype(np.float64), b.astype(np.float64)
    with np.errstate(invalid="ignore"):
        diff = np.abs(x - y)
    nan_x, nan_y = np.isnan(x), np.isnan(y)
    diff[nan_x & nan_y] = 0.0
    diff[nan_x ^ nan_y] = np.inf
    diff[np.isnan(diff)] = np.inf  # inf - inf
    return float(diff.max())


def difference(name: str, a: np.ndarray, b: np.ndarray) -> Difference:
    if a.dtype != b.dtype:
        reason = f"dtype {a.dtype} -> {b.dtype}"
    elif a.shape != b.shape:
        reason = f"shape {a.shape} -> {b.shape}"
    else:
        reason = "values"
    return Difference(name, reason, max_abs_diff(a, b))


def leaf(name: str) -> str:
    return name.rpartition("/")[2]


def find_moves(
    before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray]
) -> dict[str, str]:
    """Each name only in ``before`` whose bits an array only in ``after`` has, to
    that name: first those whose last path part is the same, then any (each name
    taken once, in sorted order)."""
    gone = sorted(set(before) - set(after))
    new = sorted(set(after) - set(before))
    moves: dict[str, str] = {}
    for same_leaf in (True, False):
        for name in (n for n in gone if n not in moves):
            matches = [
                n
                for n in new
                if (leaf(n) == leaf(name) or not same_leaf)
                and same_bits(before[name], after[n])
            ]
            if matches:
                moves[name] = matches[0]
                new.remove(matches[0])
    return dict(sorted(moves.items()))


def compare_arrays(
    before: Mapping[str, np.ndarray], after: Mapping[str, np.ndarray]
) -> Comparison:
    """``before`` and ``after`` (name -> array) compared bit for bit by name, and
    the names in one only sorted into moved, removed and added."""
    same = {n: same_bits(before[n], after[n]) for n in sorted(set(before) & set(after))}
    moves = find_moves(before, after)
    return Comparison(
        equal=tuple(n for n, equal in same.items() if equal),
        differ=tuple(
            difference(n, before[n], after[n]) for n, equal in same.items() if not equal
        ),
        removed=tuple(n for n in sorted(set(before) - set(after)) if n not in moves),
        added=tuple(
            n for n in sorted(set(after) - set(before)) if n not in set(moves.values())
        ),
        moved=tuple(moves.items()),
    )


def flatten(value: Any, path: str = "") -> dict[str, Any]:
    """A JSON value's leaves by path (``runs[0]/static/hidden``)."""
    if isinstance(value, Mapping):
        items = [(f"{path}/{k}" if path else str(k), v) for k, v in value.items()]
    elif isinstance(value, list):
        items = [(f"{path}[{i}]", v) for i, v in enumerate(value)]
    else:
        return {path: value}
    return {p: x for key, v in items for p, x in flatten(v, key).items()}


def same_value(a: Any, b: Any) -> bool:
    both_nan = isinstance(a, float) and isinstance(b, float) and math.isnan(a)
    return (both_nan and math.isnan(b)) or (type(a) is type(b) and a == b)


@dataclasses.dataclass(frozen=True)
class JsonComparison:
    """Two JSON documents' leaves: those that differ (``path: a -> b``), and the
    paths in one only."""

    differ: tuple[str, ...] = ()
    removed: tuple[str, ...] = ()
    added: tuple[str, ...] = ()


def compare_json(before: Any, after: Any) -> JsonComparison:
    old, new = flatten(before), flatten(after)
    return JsonComparison(
        differ=tuple(
            f"{p}: {json.dumps(old[p])} -> {json.dumps(new[p])}"
            for p in sorted(set(old) & set(new))
            if not same_value(old[p], new[p])
        ),
        removed=tuple(sorted(set(old) - set(new))),
        added=tuple(sorted(set(new) - set(old))),
    )


@dataclasses.dataclass(frozen=True)
class Case:
    """One run of the comparison: an env, an agent and words over its config."""

    env: str
    agent: str
    extra: tuple[tuple[str, str], ...] = ()
    suffix: str = ""

    @property
    def name(self) -> str:
        return f"{self.env}-{self.agent}{self.suffix}"

    def words(self) -> list[str]:
        return run_words(self.env, self.agent, self.extra)


# Beyond one run per agent and env: the draws held for an episode (the loop's
# ``episode_key``), which no agent holds by default.
VARIANTS = (
    Case("CartPole", "ipblr", (("draw", "episode"),), "-episode-draw"),
    Case("CartPole", "noisynet", (("draw", "episode"),), "-episode-draw"),
)


def cases(envs: Sequence[str], agents: Sequence[str]) -> list[Case]:
    """Each agent on each env, then the :data:`VARIANTS` of those."""
    plain = [Case(env, agent) for env in envs for agent in agents]
    return plain + [v for v in VARIANTS if v.env in envs and v.agent in agents]


def run_words(env: str, agent: str, extra: Iterable[tuple[str, str]] = ()) -> list[str]:
    """The command's words for ``agent`` on ``env``, the ``(key, value)`` pairs of
    ``extra`` over them (``out`` aside): the same in both checkouts."""
    refits = agent in ("ipblr", "bdqn")
    blocks = 2 if refits else 1
    block = BLR_EVERY if refits else BLOCK_STEPS
    budget = {
        "warmup": str(WARMUP),
        "steps": str(WARMUP + blocks * block),
        # smaller than the run's steps, so that the buffer wraps round
        "buffer_size": str(1000 if refits else 2000),
    }
    words = (
        ENV_WORDS[env]
        | {"agent": agent}
        | RUN
        | budget
        | NETWORK
        | AGENT_WORDS[agent]
        | ENV_AGENT_WORDS.get((env, agent), {})
        | dict(extra)
    )
    return [f"{key}={value}" for key, value in words.items()]


def subprocess_env(checkout: Path, devices: int) -> dict[str, str]:
    env = {**os.environ, "PYTHONPATH": str(checkout)}
    flags = " ".join(
        f for f in env.get("XLA_FLAGS", "").split() if DEVICE_COUNT_FLAG not in f
    )
    env["XLA_FLAGS"] = f"{flags} {DEVICE_COUNT_FLAG}={devices}".strip()
    return env


def is_finished(out: Path, words: Sequence[str]) -> bool:
    """Whether ``out`` holds the finished files of the command of ``words``."""
    if not all((out / name).is_file() for name in FINISHED):
        return False
    saved = json.loads((out / CONFIG).read_text()).get("command", [])
    return [w for w in saved[3:] if not w.startswith("out=")] == list(words)


def run_once(checkout: Path, words: Sequence[str], out: Path, devices: int) -> float:
    """``python -m experiments.run WORDS out=OUT`` in ``checkout`` (a fresh ``out``):
    its wall seconds; ``RuntimeError`` if it fails."""
    shutil.rmtree(out, ignore_errors=True)
    out.parent.mkdir(parents=True, exist_ok=True)
    command = [sys.executable, "-c", LAUNCH, str(checkout), *words, f"out={out}"]
    start = time.perf_counter()
    done = subprocess.run(
        command,
        cwd=checkout,
        env=subprocess_env(checkout, devices),
        capture_output=True,
        text=True,
        check=False,
        timeout=RUN_TIMEOUT_S,
    )
    seconds = time.perf_counter() - start
    log = out.with_suffix(".log")
    log.write_text(done.stdout + done.stderr)
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(
            f"{checkout}: {out.name} failed (exit {done.returncode}): {last}; see {log}"
        )
    return seconds


def list_agents(checkout: Path) -> list[str]:
    """``ipblr_jax.agents.FAMILIES`` of ``checkout``, read in a subprocess there."""
    done = subprocess.run(
        [sys.executable, "-c", LIST_AGENTS, str(checkout)],
        cwd=checkout,
        env=subprocess_env(checkout, 1),
        capture_output=True,
        text=True,
        check=False,
    )
    if done.returncode != 0:
        last = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"{checkout}: cannot list the agents: {last}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def load_arrays(path: Path, skip: Iterable[str] = ()) -> dict[str, np.ndarray]:
    with np.load(path) as data:
        return {name: data[name] for name in data.files if name not in set(skip)}


def run_config(out: Path) -> dict[str, Any]:
    """``config.json`` and the checkpoint's copy of the run config, with the
    command's ``out=`` word made the same on both sides."""
    config = json.loads((out / CONFIG).read_text())
    config["command"] = [
        "out=OUT" if word.startswith("out=") else word for word in config["command"]
    ]
    with np.load(out / CHECKPOINT) as data:
        config["checkpoint_config"] = json.loads(str(data["config"]))
    return config


def summary_numbers(out: Path) -> dict[str, Any]:
    """``summary.json`` without its timings, machine and ``out``."""
    summary = json.loads((out / SUMMARY).read_text())
    return {
        path: value
        for path, value in flatten(summary).items()
        if not any(part.split("[")[0] in SUMMARY_SKIPPED for part in path.split("/"))
    }


@dataclasses.dataclass(frozen=True)
class RunResult:
    name: str
    arrays: Comparison
    config: JsonComparison
    summary: JsonComparison

    @property
    def config_same(self) -> bool:
        return self.config == JsonComparison()

    @property
    def differs(self) -> bool:
        return bool(self.arrays.differ or self.summary.differ) or not self.config_same


def compare_run(name: str, before: Path, after: Path) -> RunResult:
    """The two folders of one run compared: arrays, config, summary."""
    arrays = compare_arrays(
        load_arrays(before / METRICS), load_arrays(after / METRICS)
    ).prefixed("metrics:")
    arrays += compare_arrays(
        load_arrays(before / CHECKPOINT, NOT_COMPUTED),
        load_arrays(after / CHECKPOINT, NOT_COMPUTED),
    ).prefixed("checkpoint:")
    config = compare_json(run_config(before), run_config(after))
    summary = compare_json(summary_numbers(before), summary_numbers(after))
    return RunResult(name, arrays, config, summary)


def format_table(results: Sequence[RunResult]) -> str:
    """One markdown row per run, then the names that differ, the removed, moved and
    added ones, each once with the runs it occurs in."""
    lines = [
        "| run | compared | equal | differ | removed | added | moved | config "
        "| summary |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        a = r.arrays
        summary = f"{len(r.summary.differ)} differ" if r.summary.differ else "same"
        lines.append(
            f"| {r.name} | {a.compared} | {len(a.equal)} | {len(a.differ)} | "
            f"{len(a.removed)} | {len(a.added)} | {len(a.moved)} | "
            f"{'same' if r.config_same else 'DIFFERS'} | {summary} |"
        )
    differ = [
        f"{r.name}: {d.name} ({d.reason}, max |diff| "
        f"{'n/a' if d.max_abs_diff is None else f'{d.max_abs_diff:.3g}'})"
        for r in results
        for d in r.arrays.differ
    ]
    differ += [
        f"{r.name}: summary {line}" for r in results for line in r.summary.differ
    ]
    config = [
        f"{r.name}: config {line}"
        for r in results
        for line in (
            *r.config.differ,
            *(f"{p} only before" for p in r.config.removed),
            *(f"{p} only after" for p in r.config.added),
        )
    ]
    sections = [
        ("differ", differ + config),
        ("removed", by_name(results, lambda r: r.arrays.removed)),
        (
            "moved",
            by_name(results, lambda r: [f"{a} -> {b}" for a, b in r.arrays.moved]),
        ),
        ("added", by_name(results, lambda r: r.arrays.added)),
        ("summary fields removed", by_name(results, lambda r: r.summary.removed)),
        ("summary fields added", by_name(results, lambda r: r.summary.added)),
    ]
    for title, items in sections:
        if items:
            lines += ["", f"{title}:", *(f"- {item}" for item in items)]
    return "\n".join(lines)


def by_name(results: Sequence[RunResult], names) -> list[str]:
    """Each of the ``names(result)`` once, with the runs it occurs in."""
    runs: dict[str, list[str]] = {}
    for r in results:
        for name in names(r):
            runs.setdefault(name, []).append(r.name)
    everywhere = len(results)
    return [
        f"{name} ({'every run' if len(found) == everywhere else ', '.join(found)})"
        for name, found in sorted(runs.items())
    ]


def parse(argv: Sequence[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.tools.bits_compare",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument("--before", type=Path, required=True)
    parser.add_argument("--after", type=Path, required=True)
    parser.add_argument("--work", type=Path, help="runs folder (default: a temp one)")
    parser.add_argument("--agents", help="comma-separated (default: AFTER's FAMILIES)")
    parser.add_argument("--envs", default=",".join(ENVS), help="comma-separated")
    parser.add_argument("--reuse", action="store_true", help="keep finished runs")
    parser.add_argument("--out", type=Path, help="also write the markdown here")
    parser.add_argument("--devices", type=int, default=2, help="host devices a run")
    parser.add_argument("--list", action="store_true", help="print the commands only")
    options = parser.parse_args(argv)
    for side in ("before", "after"):
        checkout = getattr(options, side).resolve()
        if not (checkout / "experiments" / "run.py").is_file():
            parser.error(f"--{side} {checkout} is not a checkout of this repository")
        setattr(options, side, checkout)
    options.envs = options.envs.split(",")
    unknown = [env for env in options.envs if env not in ENV_WORDS]
    if unknown:
        parser.error(f"unknown env {unknown[0]!r}; allowed: {', '.join(ENV_WORDS)}")
    return options


def main(argv: Sequence[str]) -> int:
    options = parse(argv)
    try:
        agents = (
            options.agents.split(",") if options.agents else list_agents(options.after)
        )
    except RuntimeError as error:
        print(f"error: {error}", file=sys.stderr)
        return 3
    unknown = [agent for agent in agents if agent not in AGENT_WORDS]
    if unknown:
        print(
            f"error: no config for agent {unknown[0]!r} (known: "
            f"{', '.join(AGENT_WORDS)}); pass --agents",
            file=sys.stderr,
        )
        return 2
    if options.list:
        for case in cases(options.envs, agents):
            print(shlex.join(["python", "-m", "experiments.run", *case.words()]))
        return 0
    work = options.work or Path(tempfile.mkdtemp(prefix="bits-compare-"))
    print(f"# runs in {work}", file=sys.stderr, flush=True)
    results, start = [], time.perf_counter()
    for case in cases(options.envs, agents):
        for side in ("before", "after"):
            out = (work / side / case.name).resolve()
            if options.reuse and is_finished(out, case.words()):
                print(f"# {side} {case.name}: reused", file=sys.stderr, flush=True)
                continue
            checkout = getattr(options, side)
            try:
                seconds = run_once(checkout, case.words(), out, options.devices)
            except (RuntimeError, subprocess.TimeoutExpired) as error:
                print(f"error: {error}", file=sys.stderr)
                return 3
            print(f"# {side} {case.name}: {seconds:.1f} s", file=sys.stderr, flush=True)
        before, after = work / "before" / case.name, work / "after" / case.name
        results.append(compare_run(case.name, before, after))
    print(f"# {time.perf_counter() - start:.0f} s in all", file=sys.stderr)
    table = format_table(results)
    print(table)
    if options.out:
        options.out.write_text(table + "\n")
    return 1 if any(r.differs for r in results) else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
