"""Copies the generated results into the README, between its markers:

    python -m experiments.tools.readme

- ``<!-- verdicts: ... -->``: the verdict table of ``results/paper/REPORT.md``
  (``python -m experiments.report results/paper`` writes it);
- ``<!-- deepsea: ... -->``: the summary section of ``results/deepsea/REPORT.md``
  (``python -m experiments.deepsea report`` writes it).

A test checks that the README holds the reports' text word for word.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

README = Path("README.md")
BLOCKS = {  # marker -> (report, the heading from which on it is copied)
    "verdicts": (Path("results/paper/REPORT.md"), "## Verdicts"),
    "deepsea": (Path("results/deepsea/REPORT.md"), "## Summary"),
}


def section(report: str, heading: str) -> str:
    """The text of ``report`` after the line ``heading``, to the next ``## ``
    heading."""
    lines = report.splitlines()
    start = lines.index(heading) + 1
    end = start
    while end < len(lines) and not lines[end].startswith("## "):
        end += 1
    return "\n".join(lines[start:end]).strip()


def _pattern(marker: str) -> re.Pattern:
    """``<!-- marker: ... -->`` (group 1, with its newline), the text (group 2), and
    ``<!-- /marker -->`` (group 3)."""
    return re.compile(rf"(<!-- {marker}:[^>]*-->\n)(.*?)(<!-- /{marker} -->)", re.S)


def block(readme: str, marker: str) -> str:
    """The text between ``<!-- marker: ... -->`` and ``<!-- /marker -->``."""
    match = _pattern(marker).search(readme)
    if match is None:
        raise ValueError(f"README.md has no <!-- {marker}: --> ... <!-- /{marker} -->")
    return match.group(2).strip()


def _replace_block(readme: str, marker: str, text: str) -> str:
    """``readme`` with ``text`` between ``marker``'s two comments."""

    def between(match: re.Match) -> str:
        return match.group(1) + text + "\n" + match.group(3)

    return _pattern(marker).sub(between, readme)


def main() -> int:
    try:
        readme = README.read_text()
        for marker, (report, heading) in BLOCKS.items():
            text = section(report.read_text(), heading)
            block(readme, marker)  # the markers must be there
            readme = _replace_block(readme, marker, text)
    except (OSError, ValueError) as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    README.write_text(readme)
    print(f"copied {', '.join(BLOCKS)} into {README}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
