"""Builds and executes ``notebooks/reproduction.ipynb``: every figure of the
reproduction, drawn from the run folders under ``results/paper``.

Run from the repository root: ``python notebooks/build_reproduction.py``. The figures
are the ones ``python -m experiments.report results/paper`` writes next to the report;
the notebook draws them in place, from the same files, with the same functions
(:mod:`experiments.reproduction`). Set ``IPBLR_RESULTS`` to draw another results root
(the tests point it at a tiny fixture of the same format).
"""

from __future__ import annotations

import os
from pathlib import Path

import nbformat
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).with_name("reproduction.ipynb")
KERNEL = "python3"
TIMEOUT_S = 600

INTRO = """\
# Reproduction of the paper's Section 6: the figures

Each figure below is drawn from the committed run folders under `results/paper/`
(made by `python -m experiments.paper FIGURE`). The numbers, the statistical tests and
the verdict for each claim are in `results/paper/REPORT.md`
(`python -m experiments.report results/paper`). A series whose run has not finished
yet is left out of its figure; the legend gives each series' seed count."""

SETUP = """\
import os
from pathlib import Path

from matplotlib import pyplot as plt

from experiments import reproduction

ROOT = Path(os.environ.get("IPBLR_RESULTS", "../results/paper")).resolve()
series, data = reproduction.load_all(ROOT)
print(f"{len(data)} finished series under {ROOT}")"""

FIGURES = {
    "fig2": "## Figure 2: every agent on the three envs\n\nBy episode (the paper's "
    "axis) and by env step (fairness rule 6).",
    "ablation": "## Ablation: prior {informative, zero} x beta {adaptive, fixed}",
    "fig4a": "## Figure 4a: adaptive beta against fixed beta, CartPole",
    "target": "## Target-network sensitivity: dqn and noisynet",
    "fig3": "## Figure 3: the feature dim Omega and the activation",
    "fig4bc": "## Figures 4b and 4c: beta over training, and the MSE of the prior mean, "
    "the first and the last iteration of Algorithm 2",
}


def build() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    cells = [nbformat.v4.new_markdown_cell(INTRO), nbformat.v4.new_code_cell(SETUP)]
    for name, text in FIGURES.items():
        cells.append(nbformat.v4.new_markdown_cell(text))
        code = (
            f'fig = reproduction.draw("{name}", data, series)\n'
            f'print("DREW {name}", len(fig.axes))\n'
            "plt.show()"
        )
        cells.append(nbformat.v4.new_code_cell(code))
    nb.cells = cells
    nb.metadata["kernelspec"] = {
        "name": KERNEL,
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def execute(nb: nbformat.NotebookNode, cwd: Path, results: Path | None = None):
    """Runs ``nb`` in a fresh kernel in ``cwd``, on ``results`` if given."""
    previous = os.environ.get("IPBLR_RESULTS")
    if results is not None:
        os.environ["IPBLR_RESULTS"] = str(results)  # the kernel inherits it
    try:
        client = NotebookClient(
            nb,
            timeout=TIMEOUT_S,
            kernel_name=KERNEL,
            resources={"metadata": {"path": str(cwd)}},
        )
        client.execute()
    finally:
        if previous is None:
            os.environ.pop("IPBLR_RESULTS", None)
        else:
            os.environ["IPBLR_RESULTS"] = previous
    return nb


def main() -> None:
    nb = execute(build(), NOTEBOOK.parent)
    nbformat.write(nb, NOTEBOOK)
    print(f"wrote {NOTEBOOK}")


if __name__ == "__main__":
    main()
