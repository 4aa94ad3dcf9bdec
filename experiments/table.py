"""Markdown tables of finished runs, per seed: ``python -m experiments.table OUT...``.

Reads each ``OUT/summary.json`` written by ``experiments.run`` and prints one row per
run or sweep point: ``final_return`` (mean of the last 100 training episodes) and
``eval_return`` (the last greedy evaluation) for every seed, and their means.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path


def rows(out: Path) -> list[str]:
    summary = json.loads((out / "summary.json").read_text())
    lines = []
    for point in summary["points"]:
        per_seed = point["per_seed"]
        final = " / ".join(f"{v:.0f}" for v in per_seed["final_return"])
        evals = " / ".join(f"{v:.0f}" for v in per_seed["eval_return"])
        lines.append(
            f"| {summary['env_id']} | {point['label']} | {final} | "
            f"{point['final_return']['mean']:.1f} | {evals} | "
            f"{point['eval_return']['mean']:.1f} | {point['steps_per_s']:.0f} |"
        )
    return lines


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python -m experiments.table OUT [OUT ...]", file=sys.stderr)
        return 2
    header = [
        "| env | run | final_return per seed | mean | eval_return per seed | mean "
        "| steps/s |",
        "|---|---|---|---|---|---|---|",
    ]
    lines = []
    for name in argv:
        out = Path(name)
        if not (out / "summary.json").is_file():
            print(
                f"error: {out} holds no finished run (no summary.json)", file=sys.stderr
            )
            return 2
        lines += rows(out)
    print("\n".join(header + lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
