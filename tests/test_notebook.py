"""Executes the Figure 1 notebook and checks that its numbers support its claims."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import nbformat
import pytest

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
NOTEBOOK = NOTEBOOKS / "figure1_informative_prior.ipynb"


def _load_builder():
    spec = importlib.util.spec_from_file_location(
        "build_figure1", NOTEBOOKS / "build_figure1.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _metrics(nb) -> dict:
    for cell in nb.cells:
        for output in cell.get("outputs", []):
            for line in output.get("text", "").splitlines():
                if line.startswith("FIGURE1_METRICS "):
                    return json.loads(line.removeprefix("FIGURE1_METRICS "))
    raise AssertionError("the notebook printed no FIGURE1_METRICS line")


@pytest.fixture(scope="module")
def executed():
    """The stored notebook, outputs cleared, run top to bottom in a fresh kernel."""
    builder = _load_builder()
    nb = nbformat.read(NOTEBOOK, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    # nbclient raises CellExecutionError if any cell fails.
    return builder.execute(nb, NOTEBOOKS)


def test_stored_notebook_is_the_built_one_with_outputs():
    stored = nbformat.read(NOTEBOOK, as_version=4)
    built = _load_builder().build()
    assert [c.source for c in stored.cells] == [c.source for c in built.cells], (
        "notebook out of date: run python notebooks/build_figure1.py"
    )
    code = [c for c in stored.cells if c.cell_type == "code"]
    assert all(c.execution_count for c in code), "stored notebook was not executed"
    assert any("image/png" in o.get("data", {}) for c in code for o in c.outputs), (
        "stored notebook has no figure"
    )


def test_notebook_runs_and_its_numbers_support_its_claims(executed):
    metrics = _metrics(executed)
    flat = metrics["non-informative"]
    ip = metrics["IP-BLR"]
    full = metrics["full posterior"]
    # IP-BLR keeps the mean on [0, 4], which its data never saw.
    assert ip["rmse [0, 4]"] < 0.25 * flat["rmse [0, 4]"]
    # It does not keep the uncertainty: S' does not depend on the prior mean.
    assert ip["std [0, 4]"] == pytest.approx(flat["std [0, 4]"], rel=1e-6)
    assert ip["std [4, 10]"] == pytest.approx(flat["std [4, 10]"], rel=1e-6)
    # Exact sequential Bayes keeps both.
    assert full["std [0, 4]"] < 0.2 * ip["std [0, 4]"]
    assert full["rmse [0, 4]"] <= ip["rmse [0, 4]"]
    # On the data they all saw, the three priors fit alike.
    for fit in (flat, ip, full):
        assert fit["rmse [4, 10]"] < 0.1
    # Panel (a) is the uncertain one on [6, 10], as in the paper.
    first = metrics["(a) first fit, [0, 6]"]
    assert first["std [4, 10]"] > 5 * first["std [0, 4]"]
