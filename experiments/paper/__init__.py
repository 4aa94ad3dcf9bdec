"""The paper's Section 6, one command per figure:
``python -m experiments.paper FIGURE``.

A study on the shared figure layer (:mod:`experiments.figures.suite`): each figure is
a list of cells, one ``experiments.run`` command each, in ``ROOT/<figure>/<cell>``,
listed by ``python -m experiments.paper --list``. Cells that another figure already
ran are not run twice: the report reads them from there.

* :mod:`~experiments.paper.settings`: the figures, their cells and the protocol;
* :mod:`~experiments.paper.extra`: the figures outside the paper's claims (bootdqn,
  the tuning included, and ipblr with its DeepSea deep-exploration option);
* :mod:`~experiments.paper.series`: which folder each curve is, and its measures;
* :mod:`~experiments.paper.measures`: comparisons and the normalised aggregate;
* :mod:`~experiments.paper.verdicts`: each claim's rule, verdict and reason;
* :mod:`~experiments.paper.rules`: each claim's rule in words, as the report prints it;
* :mod:`~experiments.paper.tables`, :mod:`~experiments.paper.figures` and
  :mod:`~experiments.paper.report`: ``results/paper/REPORT.md`` and its figures.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

from experiments.figures import suite
from experiments.paper import report, settings

SUITE = suite.Suite(
    "experiments.paper",
    settings.ALL_FIGURES,
    settings.cells,
    settings.ROOT,
    report.write_report,
)


def main(argv: Sequence[str] | None = None) -> int:
    return suite.main(sys.argv[1:] if argv is None else list(argv), SUITE)
