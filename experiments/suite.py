"""The figure layer every study shares: ``python -m experiments.STUDY FIGURE``.

A study (a package under ``experiments/``, such as :mod:`experiments.paper`) is a
family of figures, and a figure is a list of *cells*: one ``experiments.run`` command
each, with its own folder ``ROOT/<figure>/<cell>``. :func:`main` runs the cells in
order, each in its own process, and skips every cell whose folder already holds a
finished run, so an interrupted figure goes on where it stopped (an interrupted cell
resumes from its checkpoint). ``extend=true`` runs the next seeds of the cells the
study flags, in ``<cell>-more``. ``parts=N`` runs each chosen cell as N runs of
consecutive seeds (``<cell>-part<i>of<N>``), each short enough for one working session;
:mod:`experiments.parts` reads them back as the cell once all have finished.

Each study package defines ``SUITE``, a :class:`Suite`; :func:`study_of` finds the
study of a results folder, for ``python -m experiments.report ROOT``. This module
knows no study.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import importlib
import os
import pkgutil
import signal
import subprocess
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import experiments
from experiments import args, folder, keys
from experiments import plan as plan_module
from experiments.args import RUN, STATIC, Key, field_docs, fmt
from experiments.parts import part_cells, part_counts, seed_folders

EXTENSION = "-more"  # the folder of a cell's extra seeds (extend=true): <cell>-more
# Every study tunes each agent over 4 configurations of its own free hyperparameters
# (equal tuning effort); the paper's value is kept where it gives one (BDQN's beta).
TUNING_GRID: dict[str, dict[str, tuple[float, ...]]] = {
    "ipblr": {"sigma": (0.3, 1, 3, 10)},
    "bdqn": {"sigma": (0.03, 0.1, 0.3, 1), "beta": (100,)},
    "noisynet": {"noisy_sigma_0": (0.1, 0.25, 0.5, 1)},
    "dqn": {"eps_decay_steps": (5000, 20000), "eps_end": (0.01, 0.05)},
    "bootdqn": {"prior_scale": (1, 3, 5, 10)},  # K = 20 (its default)
}
# The paper's four agents, whose series its claims and figures compare; bootdqn is the
# field's positive control for deep exploration, run beside them (not one of them).
PAPER_AGENTS = ("ipblr", "bdqn", "noisynet", "dqn")
TUNED_KEYS = {agent: tuple(grid) for agent, grid in TUNING_GRID.items()}


@dataclasses.dataclass(frozen=True)
class Cell:
    """One ``experiments.run`` command of a figure."""

    figure: str
    name: str  # the folder name under ROOT/<figure>
    words: tuple[str, ...]  # experiments.run's key=value words, out= excluded

    def out(self, root: Path) -> Path:
        return root / self.figure / self.name

    def command(self, root: Path) -> list[str]:
        return [*self.words, f"out={self.out(root)}"]


@dataclasses.dataclass(frozen=True)
class Options:
    """The figure command's own keys (every other key goes to each cell's run).

    Attributes:
        root: where the figures' folders live; null: the suite's (results/paper,
            results/deepsea).
        envs: the envs to run (a subset of the figure's).
        cells: run only the cells whose name matches one of these patterns
            (fnmatch: * and ?).
        seeds: seeds per cell; null: the protocol's (tuning 3, fig3 5, others 10).
        episodes: episodes per cell; null: the protocol's (tuning 300, others 1000).
        dry_run: print the cells and their state, run nothing.
        extend: instead of the cells, run as many more seeds (first_seed = the cell's
            seed count, folder <cell>-more) for each flagged cell. experiments.paper
            flags the cells whose series is in a tie of claims (a)-(d) in the report
            ("20 seeds where the CI at 10 straddles") and every Figure 3 cell of an
            env where claim (e) is a tie ("10 where a verdict is borderline");
            experiments.deepsea flags the sizes cells at N >= 30 (5 seeds first).
        parts: run each chosen cell (or, with extend, its extension) as this many
            runs (N) of consecutive seeds, as even as can be, in <cell>-part<i>of<N>,
            so that each fits in one working session (on a 2-device CPU, 2 seeds a
            run, one per device, is the fastest per seed); the reports read them as
            the cell once all have finished. A finished cell (its folder or its
            parts) is left as it is; one begun in parts goes on in them.
    """

    root: str | None = None
    envs: tuple[str, ...] | None = None
    cells: tuple[str, ...] | None = None
    seeds: int | None = None
    episodes: int | None = None
    dry_run: bool = False
    extend: bool = False
    parts: int = 1


OPTION_KEYS = {
    "root": Key("root", RUN, str, None, ""),
    "envs": Key("envs", STATIC, str, None, ""),  # a list is allowed
    "cells": Key("cells", STATIC, str, None, ""),
    "seeds": Key("seeds", RUN, int, None, ""),
    "episodes": Key("episodes", RUN, int, None, ""),
    "dry_run": Key("dry_run", RUN, bool, False, ""),
    "extend": Key("extend", RUN, bool, False, ""),
    "parts": Key("parts", RUN, int, 1, ""),
}
for _name, _help in field_docs(Options).items():
    OPTION_KEYS[_name] = dataclasses.replace(OPTION_KEYS[_name], help=_help)
# The cells' own keys are the figure's to set: passing one would break the protocol.
RESERVED = ("env", "agent", "seed", "out", "resume", "overwrite", "steps")
PASSED_KEYS = {  # one process per cell: jax.distributed's keys are not passed
    name: key
    for name, key in keys.KEYS.items()
    if name not in RESERVED + keys.PROCESS_KEYS
}
PASSED_KEYS.pop("seeds")
PASSED_KEYS.pop("episodes")


@dataclasses.dataclass(frozen=True)
class Suite:
    """A family of figures run by one command: ``python -m PROGRAM FIGURE``."""

    program: str
    figures: tuple[str, ...]  # in run order; the first (tuning) reads no other
    cells: Callable[..., list[Cell]]  # (figure, root, envs, blr_size) -> cells
    root: Path
    # root -> the (figure, cell) pairs that extend=true gives their next seeds
    flagged: Callable[[Path], set[tuple[str, str]]]
    flagged_doc: str  # what those are, for the message when there are none
    write_report: Callable[[Path], Path]  # root -> the REPORT.md it wrote


def studies() -> list[Suite]:
    """The ``SUITE`` of every study package under ``experiments/``."""
    found = []
    for module in pkgutil.iter_modules(experiments.__path__):
        if module.ispkg:
            package = importlib.import_module(f"experiments.{module.name}")
            found.append(package.SUITE)
    return found


def study_of(root: Path) -> Suite | None:
    """The study whose first figure (its tuning) has a cell folder in ``root``."""
    for suite in studies():
        first = suite.figures[0]
        if any(cell.out(root).is_dir() for cell in suite.cells(first, root)):
            return suite
    return None


def point_values(point: Mapping, config: Mapping, agent: str) -> dict[str, float]:
    """``{key: value}`` over ``TUNED_KEYS[agent]`` of one summary point, read from its
    hyperparameters or, for a static key, from its run's config."""
    names = TUNED_KEYS[agent]
    if all(name in point["hparams"] for name in names):
        return {name: point["hparams"][name] for name in names}
    static = keys.flat_static(config["runs"][point["run"]]["static"])
    values = {}
    for name in names:
        if name in point["hparams"]:
            values[name] = point["hparams"][name]
        else:
            values[name] = static[name]
    return values


def words_of(values: Mapping[str, Any]) -> list[str]:
    """``key=value`` words; a list of one value is that value."""
    out = []
    for name, value in values.items():
        if isinstance(value, (list, tuple)) and len(value) == 1:
            value = fmt(value[0])
        elif isinstance(value, (list, tuple)):
            value = "[" + ",".join(fmt(v) for v in value) + "]"
        else:
            value = fmt(value)
        out.append(f"{name}={value}")
    return out


def make_cell(figure, name, env, agent, protocol, **values) -> Cell:
    """The cell ``figure/name``: ``env``, ``agent``, its values, then the protocol."""
    words = words_of({"env": env, "agent": agent, **values, **protocol})
    return Cell(figure, name, tuple(words))


def cell_agent(cell: Cell) -> str:
    """The agent of a cell's command."""
    words = dict(w.partition("=")[::2] for w in cell.words)
    return words.get("agent", keys.KEYS["agent"].default)


def takes(cell: Cell, name: str) -> bool:
    """Whether ``cell``'s agent takes the key ``name``: any key but another agent's
    own (the rule of a list of agents, :mod:`experiments.plan`)."""
    return keys.agent_takes(cell_agent(cell), name)


def with_overrides(
    cell: Cell, overrides: Mapping[str, Any], passed: Sequence[str] = ()
) -> Cell:
    """``cell`` with ``overrides`` (seeds, episodes) replacing its words, and the
    ``passed`` words added where the cell does not set the key itself and its agent
    takes it (``blr_size=32`` goes to the BLR cells only)."""
    words = {w.partition("=")[0]: w for w in cell.words}
    words.update({w.partition("=")[0]: w for w in words_of(overrides)})
    for word in passed:
        name = word.partition("=")[0].strip()
        if takes(cell, name):
            words.setdefault(name, word)
    return dataclasses.replace(cell, words=tuple(words.values()))


def parse(
    argv: Sequence[str], suite: Suite
) -> tuple[str, Options, dict[str, Any], list[str]]:
    """The figure, the options, the overrides and the passed words."""
    if not argv or argv[0] in ("-h", "--help"):
        raise args.HelpRequested
    figure, rest = argv[0], list(argv[1:])
    if figure not in suite.figures:
        raise ValueError(
            f"unknown figure {figure!r}; one of: {', '.join(suite.figures)}"
        )
    own = [w for w in rest if w.partition("=")[0].strip() in OPTION_KEYS]
    passed = [w for w in rest if w not in own]
    for word in passed:
        name = word.partition("=")[0].strip()
        if name in RESERVED:
            raise ValueError(
                f"{name} is set by the figure ({figure}); it cannot be passed"
            )
    values = args.parse_words(own, OPTION_KEYS)
    for name in ("envs", "cells"):
        if name in values:
            values[name] = plan_module.as_tuple(values[name])
    options = Options(**values)
    args.parse_words(passed, PASSED_KEYS)  # the passed words must be run keys
    overrides = {k: getattr(options, k) for k in ("seeds", "episodes")}
    overrides = {k: v for k, v in overrides.items() if v is not None}
    return figure, options, overrides, passed


def extensions(todo: Sequence[Cell], flagged: set[tuple[str, str]]) -> list[Cell]:
    """The ``<cell>-more`` cells (the next seeds, as many again, same base seed) of
    the ``flagged`` cells among ``todo``."""
    out = []
    for cell in todo:
        if (cell.figure, cell.name) in flagged:
            words = dict(w.partition("=")[::2] for w in cell.words)
            more = with_overrides(cell, {"first_seed": int(words["seeds"])})
            out.append(dataclasses.replace(more, name=cell.name + EXTENSION))
    return out


def chosen_cells(
    suite: Suite, figure: str, options: Options, overrides, passed, root: Path
) -> list[Cell]:
    """The figure's cells that the options select, with the overrides and passed
    words; with ``extend``, their flagged cells' extensions instead; each as the
    runs that make it up (its parts, with ``parts``: :func:`_as_run`)."""
    given = args.parse_words(passed, PASSED_KEYS)
    blr_size = given.get("blr_size", keys.KEYS["blr_size"].default)
    cells = suite.cells(figure, root, options.envs, blr_size=blr_size)
    todo = [with_overrides(c, overrides, passed) for c in cells]
    if options.cells is not None:
        patterns = options.cells
        todo = [c for c in todo if any(fnmatch.fnmatch(c.name, p) for p in patterns)]
        if not todo:
            raise ValueError(f"no cell of {figure} matches {', '.join(patterns)}")
    if options.extend:
        todo = extensions(todo, suite.flagged(root))
    runs = []
    for cell in todo:
        runs += _as_run(cell, options.parts, root)
    return runs


def _as_run(cell: Cell, parts: int, root: Path) -> list[Cell]:
    """The runs that make up ``cell``: those that finished it (its own folder, or its
    parts); else its ``parts`` parts, or with ``parts=1`` the parts it was begun in,
    if any, so that the plain figure command goes on with them."""
    out = cell.out(root)
    done = seed_folders(out)
    if done == [out]:
        return [cell]
    if done:
        return part_cells(cell, len(done))
    begun = part_counts(out)
    if parts == 1 and begun:
        return part_cells(cell, begun[0])
    return part_cells(cell, parts)


def plan_of(cell: Cell, root: Path) -> plan_module.Plan:
    """The validated plan of one cell (``ValueError`` naming the cell if it is bad)."""
    try:
        return plan_module.parse_plan(cell.command(root))
    except ValueError as error:
        raise ValueError(f"{cell.figure}/{cell.name}: {error}") from None


def status(plan: plan_module.Plan) -> str:
    """``finished``, ``resumable``, ``new`` or why the folder cannot be used."""
    try:
        state = folder.inspect(plan)
    except ValueError as error:
        return f"unusable ({error})"
    if state.finished_summary is not None:
        return "finished"
    return "resumable" if any(state.resumable) else "new"


class _Forward:
    """Forwards SIGTERM to the running cell, which checkpoints and exits 143."""

    def __init__(self):
        self.child: subprocess.Popen | None = None
        self.stopped = False

    def __enter__(self):
        self.previous = signal.signal(signal.SIGTERM, self._handle)
        return self

    def __exit__(self, *exc):
        signal.signal(signal.SIGTERM, self.previous)

    def _handle(self, signum, frame):
        self.stopped = True
        if self.child is not None and self.child.poll() is None:
            self.child.send_signal(signal.SIGTERM)


def main(argv: Sequence[str], suite: Suite) -> int:
    """Runs the cells of ``argv``'s figure that are not finished; the exit code."""
    try:
        figure, options, overrides, passed = parse(argv, suite)
        root = Path(options.root) if options.root is not None else suite.root
        folder.check_tree(root)  # every finished folder whole before any is read
        todo = chosen_cells(suite, figure, options, overrides, passed, root)
        plans = [plan_of(cell, root) for cell in todo]
    except args.HelpRequested:
        print(help_text(suite))
        return 0
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    states = [status(p) for p in plans]
    for cell, state in zip(todo, states, strict=True):
        if state.startswith("unusable"):
            print(f"error: {cell.figure}/{cell.name}: {state}", file=sys.stderr)
            return 2
    if options.extend and not todo:
        print(f"{figure}: no cell is {suite.flagged_doc}; nothing to extend")
    for cell, state in zip(todo, states, strict=True):
        print(f"[{state}] python -m experiments.run {' '.join(cell.command(root))}")
    if options.dry_run:
        return 0
    return run_cells(todo, states, root)


def run_cells(todo: Sequence[Cell], states: Sequence[str], root: Path) -> int:
    """Runs each unfinished cell in its own process, in order; the exit code (the
    first failing cell's, 143 once a SIGTERM stopped them)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    with _Forward() as forward:
        for cell, state in zip(todo, states, strict=True):
            if state == "finished" or forward.stopped:
                continue
            command = [sys.executable, "-m", "experiments.run", *cell.command(root)]
            print(f"== {cell.figure}/{cell.name}", flush=True)
            forward.child = subprocess.Popen(command, env=env)
            while True:
                try:
                    code = forward.child.wait()
                    break
                except KeyboardInterrupt:  # the cell got the Ctrl-C too: let it save
                    forward.stopped = True
            forward.child = None
            if code != 0:
                print(
                    f"{cell.figure}/{cell.name} exited {code}; rerun to go on",
                    file=sys.stderr,
                )
                return code
    return 143 if forward.stopped else 0


def help_text(suite: Suite) -> str:
    figures = ", ".join(suite.figures)
    reserved = ", ".join(RESERVED)
    lines = [
        f"usage: python -m {suite.program} FIGURE [key=value ...]",
        "",
        f"FIGURE: one of {figures} (run in this order: each figure after",
        "tuning reads the tuned values from ROOT/tuning). Runs each cell of the figure",
        "(one experiments.run command, folder ROOT/FIGURE/CELL) that is not finished.",
        "",
        "keys:",
    ]
    for key in OPTION_KEYS.values():
        lines.append(f"  {key.name}: {key.help}")
    lines += [
        "",
        "Every other key=value (an experiments.run key other than "
        f"{reserved}) is passed to every cell that does not set it itself,",
        "e.g. for a tiny test; an agent's own key (blr_size, eps_end, ...) only to the",
        "cells of the agents that have it (so one tiny protocol serves every figure).",
        "The reference BDQN refits on 10 x the blr_size in effect.",
    ]
    return "\n".join(lines)
