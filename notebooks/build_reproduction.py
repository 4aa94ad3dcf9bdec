"""Builds and executes ``notebooks/reproduction.ipynb``: every figure of the
reproduction, drawn from the run folders under ``results/paper``.

Run from the repository root: ``python notebooks/build_reproduction.py``. The figures
are the ones ``python -m experiments.report results/paper`` writes next to the report;
the notebook draws them in place, from the same files, with the same functions
(:mod:`experiments.paper.figures`). Set ``IPBLR_RESULTS`` to draw another results root
(the tests point it at a tiny fixture of the same format), and ``IPBLR_DEEPSEA`` for
the DeepSea results (``results/deepsea``).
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

from experiments.paper.figures import draw
from experiments.paper.series import load_all

ROOT = Path(os.environ.get("IPBLR_RESULTS", "../results/paper")).resolve()
series, data = load_all(ROOT)
print(f"{len(data)} finished series under {ROOT}")"""

FIGURES = {
    "fig2": "## Figure 2: every agent on the three envs\n\nBy episode (the paper's "
    "axis) and by env step (fairness rule 6).",
    "ablation": "## Ablation: prior {informative, zero} x beta {adaptive, fixed}",
    "fig4a": "## Figure 4a: adaptive beta against fixed beta, CartPole",
    "target": "## Target-network sensitivity: dqn and noisynet",
    "fig3": "## Figure 3: the feature dim Omega and the activation",
    "fig4bc": "## Figures 4b and 4c: beta over training, and the MSE of the prior "
    "mean, the first and the last iteration of Algorithm 2",
}


DEEPSEA_TEXT = """\
## DeepSea: learning time against the size N

bsuite's deep_sea protocol (`python -m experiments.deepsea`): the episodes until fewer
than 90% of the episodes so far missed the treasure, per agent, with the 2^N line of
dithering exploration. The table and the verdict are in `results/deepsea/REPORT.md`."""

DEEPSEA_CODE = """\
from experiments import deepsea

DEEPSEA = Path(os.environ.get("IPBLR_DEEPSEA", "../results/deepsea")).resolve()
found = deepsea.results(DEEPSEA)
print(f"{len(found)} finished (agent, size) cells under {DEEPSEA}")
fig = deepsea.figure(found)
print("DREW deepsea", len(fig.axes))
plt.show()
print("\\n".join(deepsea.table(found)))"""

DEEPSEA_POSTERIOR_TEXT = """\
## DeepSea: the BLR posterior, and the prior against the beta rule

Median beta and posterior trace over seeds at each refit, for ipblr, bdqn and the two
cells of `python -m experiments.deepsea prior` (the informative prior with bdqn's fixed
beta, the zero prior with ipblr's adaptive beta), then their 2 x 2 table."""

DEEPSEA_POSTERIOR_CODE = """\
cells = deepsea.factorial(DEEPSEA)
fig = deepsea.posterior_figure(found, cells)
print("DREW deepsea_posterior", len(fig.axes))
plt.show()
print("\\n".join(deepsea.factorial_table(cells)))"""

DEEPSEA_DRAW_TEXT = """\
## DeepSea: the draw held for an episode

ipblr, bdqn and noisynet with one draw of their exploration noise per episode
(`python -m experiments.deepsea draw`), beside their sizes cells, which draw every
step as Algorithm 1 does."""

DEEPSEA_DRAW_CODE = """\
held = deepsea.draws(DEEPSEA)
print("\\n".join(deepsea.draw_table(held, DEEPSEA)))"""


def build() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    cells = [nbformat.v4.new_markdown_cell(INTRO), nbformat.v4.new_code_cell(SETUP)]
    for name, text in FIGURES.items():
        cells.append(nbformat.v4.new_markdown_cell(text))
        code = (
            f'fig = draw("{name}", data, series)\n'
            f'print("DREW {name}", len(fig.axes))\n'
            "plt.show()"
        )
        cells.append(nbformat.v4.new_code_cell(code))
    cells.append(nbformat.v4.new_markdown_cell(DEEPSEA_TEXT))
    cells.append(nbformat.v4.new_code_cell(DEEPSEA_CODE))
    cells.append(nbformat.v4.new_markdown_cell(DEEPSEA_POSTERIOR_TEXT))
    cells.append(nbformat.v4.new_code_cell(DEEPSEA_POSTERIOR_CODE))
    cells.append(nbformat.v4.new_markdown_cell(DEEPSEA_DRAW_TEXT))
    cells.append(nbformat.v4.new_code_cell(DEEPSEA_DRAW_CODE))
    nb.cells = cells
    nb.metadata["kernelspec"] = {
        "name": KERNEL,
        "display_name": "Python 3",
        "language": "python",
    }
    nb.metadata["language_info"] = {"name": "python"}
    return nb


def execute(
    nb: nbformat.NotebookNode,
    cwd: Path,
    results: Path | None = None,
    deepsea: Path | None = None,
):
    """Runs ``nb`` in a fresh kernel in ``cwd``, on ``results`` and ``deepsea`` if
    given (the kernel inherits the environment)."""
    previous = {k: os.environ.get(k) for k in ("IPBLR_RESULTS", "IPBLR_DEEPSEA")}
    for name, value in (("IPBLR_RESULTS", results), ("IPBLR_DEEPSEA", deepsea)):
        if value is not None:
            os.environ[name] = str(value)
    try:
        client = NotebookClient(
            nb,
            timeout=TIMEOUT_S,
            kernel_name=KERNEL,
            resources={"metadata": {"path": str(cwd)}},
        )
        client.execute()
    finally:
        for name, value in previous.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
    return nb


def main() -> None:
    nb = execute(build(), NOTEBOOK.parent)
    nbformat.write(nb, NOTEBOOK)
    print(f"wrote {NOTEBOOK}")


if __name__ == "__main__":
    main()
