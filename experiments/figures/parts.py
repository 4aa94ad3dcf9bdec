"""A cell's seeds, and the runs (parts) that hold them.

A cell's seeds are a range in its settings, ``first_seed`` to ``first_seed + seeds -
1``; its part size (seeds per run:
:attr:`experiments.figures.suite.Cell.part_seeds`, or the figure command's
``part_seeds=``) says how the figure layer splits that range into runs. A cell run
whole has its own folder, ``<cell>``; a part has
``<cell>-seeds<a>-<b>``, seeds ``a`` to ``b`` (with the same seed keys as in one run:
``first_seed=a``). A finished part is found by that seed range, whichever part size
made it: the cell is read as its own finished folder, else as the finished parts that
cover its seeds in order (:func:`seed_folders`). Parts are also how one cell runs as
several jobs side by side (``part=I``: :func:`experiments.figures.suite.main`).
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from experiments.command import folder

PART = "-seeds{first}-{last}"  # a part of a cell: <cell>-seeds10-19
_PART = re.compile(r"-seeds(\d+)-(\d+)")


def seed_range(cell) -> tuple[int, int]:
    """``(first, count)``: the cell's seeds are ``first`` to ``first + count - 1``."""
    words = dict(w.partition("=")[::2] for w in cell.words)
    return int(words.get("first_seed", 0)), int(words["seeds"])


def part_cell(cell, first: int, count: int):
    """The part of ``cell`` that runs seeds ``first`` to ``first + count - 1``."""
    words = dict(w.partition("=")[::2] for w in cell.words)
    words.update(seeds=str(count), first_seed=str(first))
    name = cell.name + PART.format(first=first, last=first + count - 1)
    own = tuple(f"{k}={v}" for k, v in words.items())
    return dataclasses.replace(cell, name=name, words=own)


def parts_on_disk(out: Path) -> dict[tuple[int, int], Path]:
    """Every part folder of the cell whose folder is ``out``, finished or not:
    ``(first, count)`` to its path."""
    found = {}
    for path in out.parent.glob(out.name + "-seeds*-*"):
        match = _PART.fullmatch(path.name[len(out.name) :])
        if match and path.is_dir():
            first, last = (int(v) for v in match.groups())
            if last >= first:
                found[(first, last - first + 1)] = path
    return found


def finished(path: Path) -> bool:
    return (path / folder.SUMMARY).is_file()


def _cover(parts: dict[tuple[int, int], Path], first: int, stop: int | None):
    """The parts that cover the seeds from ``first`` on without a gap, in seed order,
    the longest at each seed; up to ``stop`` (``None``: as far as they go)."""
    starts: dict[int, tuple[int, Path]] = {}
    for (start, count), path in parts.items():
        if count > starts.get(start, (0, None))[0]:
            starts[start] = (count, path)
    out, at = [], first
    while at in starts and (stop is None or at < stop):
        count, path = starts[at]
        out.append(path)
        at += count
    return out, at


def seed_folders(out: Path, first: int = 0) -> list[Path]:
    """The finished folders that hold the seeds of the cell whose folder is ``out``,
    in seed order: ``[out]`` when it holds a finished run; else the finished parts
    that cover its seeds from its first seed, ``first``, on without a gap (the
    longest part at each seed); else ``[]``."""
    if finished(out):
        return [out]
    done = {k: p for k, p in parts_on_disk(out).items() if finished(p)}
    return _cover(done, first, None)[0]


def state(cell, root: Path) -> str:
    """``done`` (every seed of the cell is in a finished folder), ``partial`` (some
    seeds are, or a folder of it is begun) or ``to run``."""
    out = cell.out(root)
    first, count = seed_range(cell)
    if finished(out):
        return "done"
    on_disk = parts_on_disk(out)
    done = {k: p for k, p in on_disk.items() if finished(p)}
    if _cover(done, first, first + count)[1] >= first + count:
        return "done"
    return "partial" if on_disk or out.is_dir() else "to run"


def runs(cell, root: Path, part_seeds: int | None = None) -> list:
    """The runs that make up ``cell``, in seed order: the cell itself when its own
    folder is there (finished or begun) or one run holds its seeds; else its parts:
    those on disk (finished or begun, the longest at each seed) and, for the seeds
    they leave, new parts of ``part_seeds`` seeds (the cell's own part size when
    ``None``), each ending where a part on disk begins."""
    out = cell.out(root)
    first, count = seed_range(cell)
    size = part_seeds or cell.part_seeds or count
    on_disk = parts_on_disk(out)
    if out.is_dir() or (not on_disk and size >= count):
        return [cell]
    starts = sorted({start for start, _ in on_disk})
    found = []
    at, stop = first, first + count
    while at < stop:
        here = [(n, p) for (s, n), p in on_disk.items() if s == at]
        if here:
            n = max(n for n, _ in here)
        else:
            after = [s for s in starts if s > at]
            n = min(size, stop - at, *(s - at for s in after))
        n = min(n, stop - at)
        found.append(part_cell(cell, at, n))
        at += n
    return found
