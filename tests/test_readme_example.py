"""The README's example for outside agents, read from README.md and run verbatim."""

from __future__ import annotations

from pathlib import Path

import numpy as np

README = Path(__file__).parents[1] / "README.md"


def readme_example() -> str:
    """The README's first ``python`` code block, as written there."""
    text = README.read_text()
    start = text.index("```python\n") + len("```python\n")
    return text[start : text.index("```", start)]


EXAMPLE = readme_example()


def test_readme_example_runs_verbatim():
    namespace: dict = {}
    exec(compile(EXAMPLE, "README example", "exec"), namespace)
    num_actions, num_features = namespace["A"], namespace["D"]
    assert namespace["w"].shape == (num_actions, num_features)
    assert namespace["posterior"].mean.shape == (num_actions, num_features)
    assert namespace["history"].beta.shape == (21,)
    beta = float(namespace["beta"])
    assert np.isfinite(beta) and beta > 0
    assert 0 <= int(namespace["action"]) < num_actions
    assert len(EXAMPLE.splitlines()) <= 30
