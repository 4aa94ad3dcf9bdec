"""The JSON records of a run folder (``config.json``, ``summary.json``): written
atomically, with NaN and inf as ``null``, and read back with one-line errors."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ipblr_jax.harness import checkpoint


def write_json(path: Path, value: Any) -> None:
    """Writes ``value`` to ``path`` atomically (NaN and inf as ``null``)."""
    text = json.dumps(_jsonable(value), indent=2, allow_nan=False) + "\n"
    checkpoint.atomic_write(path, lambda file: file.write(text.encode()))


def read_json(path: Path) -> dict:
    """``path``'s JSON; ``ValueError`` in one line if it cannot be read."""
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} cannot be read ({error}); move it away") from None


def _jsonable(value: Any) -> Any:
    """NaN and inf become ``null``; NumPy scalars become Python ones."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
