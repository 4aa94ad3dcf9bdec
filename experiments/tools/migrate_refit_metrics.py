"""The one-off script that took the empty refit metrics out of the committed run
folders of the agents that never refit; kept as the record of how their
``metrics.npz`` was rewritten, run once:

    python -m experiments.tools.migrate_refit_metrics [ROOT ...]    # default: results

The training loop used to record the BLR head's refit metrics (``beta``, ``mse_last``,
``failed`` and the rest) for every agent, NaN (``failed``: 0) for the agents that never
refit. Each agent now reports its own refit metrics, and an agent that never refits
reports none, so a new run folder of dqn, noisynet, bootdqn or su has no such arrays.
For every ``ROOT/**/metrics.npz`` whose ``config.json`` names such an agent, this
script drops those arrays of its runs (``run<i>/<name>`` in a folder of several runs),
after checking that each one holds nothing (NaN, or 0 for ``failed``), and writes the
file back compressed, as the command writes it; every other array is kept as it was.
``blr_failures`` stays: the command writes it for every agent (0 where none refits). A
folder already in the new form is left as it is; a folder that cannot be rewritten is
named, and nothing is written while any can't.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from experiments.command import folder
from experiments.command.records import read_json
from ipblr_jax.agents import make_agent
from ipblr_jax.agents.blr_head import HeadMetrics
from ipblr_jax.config import static_from_dict
from ipblr_jax.harness import checkpoint


def refits(static) -> bool:
    """Whether the run's agent reports refit metrics."""
    return bool(make_agent(static, 2).refit_metrics._fields)


def dropped(config: dict, arrays: dict[str, np.ndarray]) -> list[str]:
    """The names of ``arrays`` to drop: the empty refit metrics of each run whose
    agent never refits; ``ValueError`` where such an array holds a value."""
    names = []
    runs = config["runs"]
    for i, run in enumerate(runs):
        if refits(static_from_dict(run["static"])):
            continue
        prefix = f"run{i}/" if len(runs) > 1 else ""
        for field in HeadMetrics._fields:
            name = prefix + field
            if name not in arrays:
                continue
            value = arrays[name]
            empty = np.all(value == 0) if field == "failed" else np.all(np.isnan(value))
            if not empty:
                raise ValueError(f"{name} holds values, not an empty refit metric")
            names.append(name)
    return names


def main(argv: list[str]) -> int:
    roots = [Path(a) for a in argv] or [Path("results")]
    rewrites, errors = [], []
    for root in roots:
        for path in sorted(root.rglob(folder.METRICS)):
            try:
                config = read_json(path.parent / folder.CONFIG)
                with np.load(path) as data:
                    arrays = {name: data[name] for name in data.files}
                names = dropped(config, arrays)
            except (OSError, KeyError, TypeError, ValueError) as error:
                errors.append(f"{path}: {error}")
                continue
            if names:
                kept = {k: v for k, v in arrays.items() if k not in names}
                rewrites.append((path, kept, len(names)))
    if errors:
        for line in errors:
            print(f"error: {line}", file=sys.stderr)
        print("nothing written", file=sys.stderr)
        return 2
    for path, kept, count in rewrites:
        checkpoint.atomic_write(
            path, lambda file, kept=kept: np.savez_compressed(file, **kept)
        )
        print(f"rewrote {path} ({count} arrays dropped)")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
