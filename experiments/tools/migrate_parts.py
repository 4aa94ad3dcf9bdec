"""The one-off script that renamed the committed run folders to one way of holding a
cell's seeds; kept as the record of how they were renamed, run once:

    python -m experiments.tools.migrate_parts [ROOT ...]    # default: results

Before, a cell's extra seeds sat in ``<cell>-more`` (``extend=true``), and a cell or
its extra seeds run as N runs in ``<cell>-part<i>of<N>`` and
``<cell>-more-part<i>of<N>``.
Now every part of a cell is named by its seed range, ``<cell>-seeds<a>-<b>``
(:mod:`experiments.figures.parts`). For every cell that has such folders, this script
renames each of them, and the cell's own folder beside them (which then holds only its
first seeds), to ``<cell>-seeds<a>-<b>``, ``a`` and ``b`` read from the folder's
``config.json`` (``first_seed``, ``seeds``), and rewrites the ``out`` that its
``config.json`` (the command's ``out=`` word) and ``summary.json`` record. Nothing else
in a folder changes. It checks first that the folders of each cell hold its seeds from
0 on without a gap or an overlap; a cell that does not is named, and nothing is
renamed or written while any does not.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

from experiments.command import folder
from experiments.command.records import read_json, write_json
from experiments.figures.parts import PART

OLD = re.compile(r"(?P<cell>.+?)(?P<more>-more)?(?:-part\d+of\d+)?")


def old_cells(root: Path) -> dict[Path, list[Path]]:
    """Each cell (its folder's path) that has ``-more`` or ``-part`` folders, with
    those folders and its own."""
    found: dict[Path, list[Path]] = {}
    for config in sorted(root.rglob(folder.CONFIG)):
        out = config.parent
        match = OLD.fullmatch(out.name)
        if match and match.group("cell") != out.name:
            found.setdefault(out.with_name(match.group("cell")), []).append(out)
    for cell, outs in found.items():
        if (cell / folder.CONFIG).exists():
            outs.insert(0, cell)
    return found


def seed_range(out: Path) -> tuple[int, int]:
    """``(first, count)`` of a folder's seeds, the same in every run it holds."""
    runs = read_json(out / folder.CONFIG)["runs"]
    ranges = {(run["first_seed"], run["seeds"]) for run in runs}
    if len(ranges) != 1:
        raise ValueError(f"{out}: its runs hold different seeds")
    return ranges.pop()


def renames(cell: Path, outs: list[Path]) -> dict[Path, Path]:
    """Each folder of ``cell`` to its new path; ``ValueError`` unless they hold the
    cell's seeds from 0 on without a gap or an overlap."""
    by_first = {}
    for out in outs:
        if not (out / folder.SUMMARY).is_file():
            raise ValueError(f"{out} holds no finished run")
        first, count = seed_range(out)
        if first in by_first:
            raise ValueError(f"{cell}: two folders begin at seed {first}")
        by_first[first] = (count, out)
    new, at = {}, 0
    for first in sorted(by_first):
        count, out = by_first[first]
        if first != at:
            raise ValueError(f"{cell}: no folder holds seed {at}")
        name = cell.name + PART.format(first=first, last=first + count - 1)
        new[out] = out.with_name(name)
        at += count
    return new


def rewrite(old: Path, new: Path) -> None:
    """Renames ``old`` to ``new`` and rewrites the ``out`` its records hold."""
    config = read_json(old / folder.CONFIG)
    summary = read_json(old / folder.SUMMARY)
    words = config["command"]
    out_words = [i for i, w in enumerate(words) if w.startswith("out=")]
    for i in out_words:
        words[i] = "out=" + _renamed(words[i].removeprefix("out="), old, new)
    summary["out"] = _renamed(summary["out"], old, new)
    old.rename(new)
    write_json(new / folder.CONFIG, config)
    write_json(new / folder.SUMMARY, summary)


def _renamed(recorded: str, old: Path, new: Path) -> str:
    if not recorded.endswith(old.name):
        raise ValueError(f"{old}: its records name another folder, {recorded!r}")
    return recorded[: -len(old.name)] + new.name


def main(argv: list[str]) -> int:
    roots = [Path(a) for a in argv] or [Path("results")]
    try:
        planned = {}
        for root in roots:
            for cell, outs in old_cells(root).items():
                planned.update(renames(cell, outs))
        for old, new in planned.items():
            if new.exists():
                raise ValueError(f"{new} exists already")
            _renamed(read_json(old / folder.SUMMARY)["out"], old, new)
    except ValueError as error:
        print(f"error: {error}; nothing was renamed", file=sys.stderr)
        return 2
    for old, new in planned.items():
        rewrite(old, new)
        print(f"{old} -> {new.name}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
