"""``python -m experiments.report OUT [OUT ...]``: the report of finished runs.

Run folders: a Markdown table, one row per run or sweep point, with every seed's numbers
(:func:`experiments.command.report.markdown_rows`). One study's results folder, such as
``python -m experiments.report results/paper`` (its study found by
:func:`experiments.figures.suite.study_of`): that study's report, written instead.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from experiments.command import folder
from experiments.command.report import MARKDOWN_HEADER, markdown_rows
from experiments.figures import suite


def main(argv: list[str]) -> int:
    if not argv or "-h" in argv or "--help" in argv:
        print("usage: python -m experiments.report OUT [OUT ...]", file=sys.stderr)
        return 0 if argv else 2
    study = suite.study_of(Path(argv[0])) if len(argv) == 1 else None
    if study is not None:
        try:
            print(f"wrote {study.write_report(Path(argv[0]))}")
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        return 0
    lines = [MARKDOWN_HEADER]
    for name in argv:
        path = Path(name) / "summary.json"
        try:
            folder.check_whole(Path(name))
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        try:
            lines += markdown_rows(json.loads(path.read_text()))
        except (OSError, ValueError, KeyError, TypeError) as error:
            reason = "no summary.json" if not path.is_file() else type(error).__name__
            print(f"error: {name} holds no finished run ({reason})", file=sys.stderr)
            return 2
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
