"""The figure layer every study shares: ``python -m experiments.STUDY FIGURE``.

A study (a package under ``experiments/``, such as :mod:`experiments.paper`) is a
family of figures, and a figure is a list of *cells*, listed by the study's settings
from constants alone: one ``experiments.run`` command each, with its seed range, its
folder ``ROOT/<figure>/<cell>`` and, where its values come from a tuning cell, the
name of that cell (read when the cell runs, :class:`Tuned`). :func:`main` runs the
cells in order, each run in its own process, and skips every run whose folder already
holds a finished run, so an interrupted figure goes on where it stopped (an
interrupted run resumes from its checkpoint). A cell's seeds run in parts of its part
size (:mod:`experiments.figures.parts`), and ``--list`` shows every cell, its seeds
and its state.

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
from experiments.command import args, folder, keys
from experiments.command import plan as plan_module
from experiments.command.args import RUN, STATIC, Key, field_docs, fmt
from experiments.figures import parts as parts_module

# The paper's four agents, whose series its claims and figures compare; bootdqn is the
# field's positive control for deep exploration, run beside them (not one of them).
PAPER_AGENTS = ("ipblr", "bdqn", "noisynet", "dqn")


@dataclasses.dataclass(frozen=True)
class Tuned:
    """The run keys a cell reads, when it runs, from the choice of tuning cells.

    Attributes:
        cells: the tuning cells it reads, as ``figure/cell``.
        values: ``root -> {key: value}``, read from those cells' folders (a
            ``ValueError`` in one line names the first that has not finished).
    """

    cells: tuple[str, ...]
    values: Callable[[Path], Mapping[str, Any]] = dataclasses.field(compare=False)


@dataclasses.dataclass(frozen=True)
class Cell:
    """One ``experiments.run`` command of a figure.

    Attributes:
        figure: its figure.
        name: its folder's name under ``ROOT/<figure>``.
        words: ``experiments.run``'s key=value words that the settings fix (its seed
            range among them: ``seeds``, ``first_seed``), out= excluded.
        tuned: the keys it reads from tuning cells when it runs (``None``: none).
        part_seeds: its part size, the seeds of one run (``None``: all in one run).
    """

    figure: str
    name: str
    words: tuple[str, ...]
    tuned: Tuned | None = None
    part_seeds: int | None = None

    def out(self, root: Path) -> Path:
        return root / self.figure / self.name

    def command(self, root: Path) -> list[str]:
        return [*self.words, f"out={self.out(root)}"]

    def resolved(self, root: Path) -> Cell:
        """The cell with the keys it reads from its tuning cells in ``root``."""
        if self.tuned is None:
            return self
        tuned = words_of(self.tuned.values(root))
        names = {w.partition("=")[0] for w in tuned}
        own = [w for w in self.words if w.partition("=")[0] not in names]
        words = (*own[:2], *tuned, *own[2:])  # after env and agent, as typed
        return dataclasses.replace(self, words=words, tuned=None)


@dataclasses.dataclass(frozen=True)
class Options:
    """The figure command's own keys (every other key goes to each cell's run).

    Attributes:
        root: where the figures' folders live; null: the suite's (results/paper,
            results/deepsea).
        envs: the envs to run (a subset of the figure's).
        cells: run only the cells whose name matches one of these patterns
            (fnmatch: * and ?).
        seeds: seeds per cell; null: the settings' (tuning 3, fig3 5, others 10, and
            more for the cells the settings give more).
        episodes: episodes per cell; null: the protocol's (tuning 300, others 1000).
        dry_run: print the runs and their state, run nothing.
        part_seeds: seeds per run: split each chosen cell's seeds into runs of this
            many (null: the cell's own part size), folders <cell>-seeds<a>-<b>; the
            reports read them as the cell. A finished part is found by its seed
            range, so a cell begun in parts goes on in them.
        part: run only the I-th run (1, 2, ...) of each chosen cell, so that several
            jobs (a SLURM array, say) run one cell's parts side by side; null: all.
    """

    root: str | None = None
    envs: tuple[str, ...] | None = None
    cells: tuple[str, ...] | None = None
    seeds: int | None = None
    episodes: int | None = None
    dry_run: bool = False
    part_seeds: int | None = None
    part: int | None = None


OPTION_KEYS = {
    "root": Key("root", RUN, str, None, ""),
    "envs": Key("envs", STATIC, str, None, ""),  # a list is allowed
    "cells": Key("cells", STATIC, str, None, ""),
    "seeds": Key("seeds", RUN, int, None, ""),
    "episodes": Key("episodes", RUN, int, None, ""),
    "dry_run": Key("dry_run", RUN, bool, False, ""),
    "part_seeds": Key("part_seeds", RUN, int, None, ""),
    "part": Key("part", RUN, int, None, ""),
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
    cells: Callable[..., list[Cell]]  # (figure, envs, blr_size) -> cells, no results
    root: Path
    write_report: Callable[[Path], Path]  # root -> the REPORT.md it wrote


LAYERS = ("command", "figures", "tools")  # the packages under experiments/ not studies


def studies() -> list[Suite]:
    """The ``SUITE`` of every study package under ``experiments/``: each package but
    :data:`LAYERS`."""
    found = []
    for module in pkgutil.iter_modules(experiments.__path__):
        if module.ispkg and module.name not in LAYERS:
            package = importlib.import_module(f"experiments.{module.name}")
            found.append(package.SUITE)
    return found


def study_of(root: Path) -> Suite | None:
    """The study whose first figure (its tuning) has a cell folder in ``root``."""
    for suite in studies():
        first = suite.figures[0]
        if any(cell.out(root).is_dir() for cell in suite.cells(first)):
            return suite
    return None


def point_values(
    point: Mapping, config: Mapping, names: Sequence[str]
) -> dict[str, float]:
    """``{key: value}`` over ``names`` (the keys a study tuned) of one summary point,
    read from its hyperparameters or, for a static key, from its run's config."""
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


def make_cell(
    figure, name, env, agent, protocol, *, tuned=None, part_seeds=None, **values
) -> Cell:
    """The cell ``figure/name``: ``env``, ``agent``, its values, then the protocol;
    ``tuned`` (:class:`Tuned`) the keys it reads from tuning cells when it runs."""
    words = words_of({"env": env, "agent": agent, **values, **protocol})
    return Cell(figure, name, tuple(words), tuned, part_seeds)


def cell_agent(cell: Cell) -> str:
    """The agent of a cell's command."""
    words = dict(w.partition("=")[::2] for w in cell.words)
    return words.get("agent", keys.KEYS["agent"].default)


def takes(cell: Cell, name: str) -> bool:
    """Whether ``cell``'s agent takes the key ``name``: any key but another agent's
    own (the rule of a list of agents, :mod:`experiments.command.plan`)."""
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


def chosen_cells(
    suite: Suite, figure: str, options: Options, overrides, passed
) -> list[Cell]:
    """The figure's cells that the options select, with the overrides and passed
    words, as the settings list them (nothing read from ``root``)."""
    given = args.parse_words(passed, PASSED_KEYS)
    blr_size = given.get("blr_size", keys.KEYS["blr_size"].default)
    cells = suite.cells(figure, options.envs, blr_size=blr_size)
    todo = [with_overrides(c, overrides, passed) for c in cells]
    if options.cells is not None:
        patterns = options.cells
        todo = [c for c in todo if any(fnmatch.fnmatch(c.name, p) for p in patterns)]
        if not todo:
            raise ValueError(f"no cell of {figure} matches {', '.join(patterns)}")
    return todo


def chosen_runs(todo: Sequence[Cell], options: Options, root: Path) -> list[Cell]:
    """The runs that make up the chosen cells
    (:func:`experiments.figures.parts.runs`), or
    with ``part`` the I-th of each, with the keys each reads from its tuning."""
    if options.part_seeds is not None and options.part_seeds < 1:
        raise ValueError(f"part_seeds={options.part_seeds}: it is at least 1")
    if options.part is not None and options.part < 1:
        raise ValueError(f"part={options.part}: the parts are counted from 1")
    runs = []
    for cell in todo:
        found = parts_module.runs(cell, root, options.part_seeds)
        if options.part is not None:
            if options.part > len(found):
                raise ValueError(
                    f"part={options.part}: {cell.figure}/{cell.name} runs as "
                    f"{len(found)} part(s)"
                )
            found = [found[options.part - 1]]
        runs += found
    return [run.resolved(root) for run in runs]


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
    """Runs the runs of ``argv``'s figure that are not finished (or, with
    ``--list``, lists every cell; ``FIGURE --list``, the figure's); the exit code."""
    if argv and argv[0] == "--list":
        return list_main(argv[1:], suite)
    if len(argv) > 1 and argv[1] == "--list" and argv[0] in suite.figures:
        return list_main(argv[2:], suite, (argv[0],))
    try:
        figure, options, overrides, passed = parse(argv, suite)
        root = Path(options.root) if options.root is not None else suite.root
        folder.check_tree(root)  # every finished folder whole before any is read
        todo = chosen_cells(suite, figure, options, overrides, passed)
        runs = chosen_runs(todo, options, root)
        plans = [plan_of(cell, root) for cell in runs]
    except args.HelpRequested:
        print(help_text(suite))
        return 0
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    states = [status(p) for p in plans]
    for cell, state in zip(runs, states, strict=True):
        if state.startswith("unusable"):
            print(f"error: {cell.figure}/{cell.name}: {state}", file=sys.stderr)
            return 2
    for cell, state in zip(runs, states, strict=True):
        print(f"[{state}] python -m experiments.run {' '.join(cell.command(root))}")
    if options.dry_run:
        return 0
    return run_cells(runs, states, root)


def list_main(
    words: Sequence[str], suite: Suite, figures: Sequence[str] | None = None
) -> int:
    """``[FIGURE] --list [root=ROOT]``: every cell of ``figures`` (None: every
    figure), its seeds, the tuning cells it reads and its state; listed from the
    settings, whatever ``ROOT`` holds."""
    roots = [w.partition("=")[2] for w in words if w.startswith("root=")]
    others = [w for w in words if not w.startswith("root=")]
    if others:
        print(f"error: --list takes only root=, got {others[0]!r}", file=sys.stderr)
        return 2
    root = Path(roots[0]) if roots else suite.root
    try:
        folder.check_tree(root)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print("\n".join(cell_lines(suite, root, figures)))
    return 0


def cell_lines(
    suite: Suite, root: Path, figures: Sequence[str] | None = None
) -> list[str]:
    """One line per cell: ``figure/cell  state  seeds a-b [in parts of k]  [reads
    the tuning cells it reads]``, the state one of done, partial, to run."""
    rows = []
    for figure in suite.figures if figures is None else figures:
        for cell in suite.cells(figure):
            first, count = parts_module.seed_range(cell)
            seeds = f"seeds {first}-{first + count - 1}"
            if cell.part_seeds is not None and cell.part_seeds < count:
                seeds += f" in parts of {cell.part_seeds}"
            reads = f"reads {', '.join(cell.tuned.cells)}" if cell.tuned else ""
            state = parts_module.state(cell, root)
            rows.append((f"{figure}/{cell.name}", state, seeds, reads))
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    padded = [
        "  ".join(text.ljust(w) for text, w in zip(row[:3], widths, strict=True))
        for row in rows
    ]
    reads = [row[3] for row in rows]
    return [f"{a}  {b}".rstrip() for a, b in zip(padded, reads, strict=True)]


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
        f"       python -m {suite.program} [FIGURE] --list [root=ROOT]",
        "",
        f"FIGURE: one of {figures} (run in this order: each figure after",
        "tuning reads the tuned values from ROOT/tuning). Runs each cell of the figure",
        "(one experiments.run command, folder ROOT/FIGURE/CELL) that is not finished.",
        "--list prints every cell of every figure, its seeds, the tuning cells it",
        "reads and its state (done, partial, to run).",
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
