"""Deep exploration on DeepSea (bsuite's ``deep_sea`` protocol), for every agent.

    python -m experiments.deepsea FIGURE [key=value ...]
    python -m experiments.deepsea report  # REPORT.md and its two figures

with FIGURE one of:

* ``tuning``: N = 10, 4 configs per agent, base seed 0, 3 seeds;
* ``sizes``: N in {10, 14, 20, 30, 40, 50} x 4 agents, 10 seeds (5 at N >= 30);
* ``prior``: N in {10, 14, 20}, each beta rule with the other prior;
* ``draw``: N in {10, 14, 20}, the draw held for an episode;
* ``control``: bootdqn at every size, dqn and ipblr at N <= 20, mapping per seed;
* ``pilot``: on tuning seeds, targets=draw vs draw-head (N = 10, 14) and the
  hyperprior's nu (N = 10);
* ``deep``: N in {10, 14, 20, 30}, ipblr and bdqn x {as is, + hyperprior, + draw
  targets, + both}.

The figures are run on the shared figure layer (:mod:`experiments.figures.suite`), like
``experiments.paper``'s (one ``experiments.run`` command per cell, finished cells
skipped, interrupted ones resumed; ``cells=[N10-*]`` narrows;
``python -m experiments.deepsea --list`` lists every cell and its state).

* :mod:`~experiments.deepsea.settings`: the protocol, the figures and their cells;
* :mod:`~experiments.deepsea.measures`: learning times, diagnostics, comparisons;
* :mod:`~experiments.deepsea.control`: the positive control (bootdqn) and its verdict;
* :mod:`~experiments.deepsea.figures` and :mod:`~experiments.deepsea.report`:
  ``results/deepsea/REPORT.md`` and its two figures.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from pathlib import Path

from experiments.deepsea import authors, deep, report, settings
from experiments.deepsea.figures import figure, posterior_figure
from experiments.deepsea.measures import draws, factorial, results
from experiments.deepsea.report import draw_table, factorial_table, table
from experiments.figures import suite

__all__ = [  # what notebooks/reproduction.ipynb draws
    "draw_table",
    "draws",
    "factorial",
    "factorial_table",
    "figure",
    "posterior_figure",
    "results",
    "table",
]


def cells(figure: str, envs=None, blr_size: int = 1000) -> list:
    """The cells of ``figure``: the ``authors`` figure's
    (:mod:`experiments.deepsea.authors`), else
    :func:`experiments.deepsea.deep.cells`'s."""
    if figure in authors.FIGURES:
        return authors.cells(figure, envs, blr_size)
    return deep.cells(figure, envs, blr_size)


SUITE = suite.Suite(
    "experiments.deepsea",
    settings.FIGURES + deep.FIGURES + authors.FIGURES,
    cells,
    settings.ROOT,
    report.write_report,
)


def main(argv: Sequence[str] | None = None) -> int:
    """A figure's cells (:func:`experiments.figures.suite.main`), or
    ``report [root=ROOT]``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "report":
        return _report(argv[1:])
    return suite.main(argv, SUITE)


def _report(words: Sequence[str]) -> int:
    """``report [root=ROOT]``: writes ROOT/REPORT.md and its figures."""
    roots = [w.partition("=")[2] for w in words if w.startswith("root=")]
    others = [w for w in words if not w.startswith("root=")]
    if others:
        print(f"error: report takes only root=, got {others[0]!r}", file=sys.stderr)
        return 2
    root = Path(roots[0]) if roots else settings.ROOT
    if not root.is_dir():
        print(f"error: no results folder {root}", file=sys.stderr)
        return 2
    try:
        print(f"wrote {report.write_report(root)}")
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    return 0
