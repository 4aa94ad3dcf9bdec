"""A figure cell run in parts: ``python -m experiments.STUDY FIGURE parts=N`` runs
each chosen cell as N runs of consecutive seeds, folders ``<cell>-part<i>of<N>``, each
short enough for one working session (a checkpoint may not outlive its session; a
finished run's folder is committed). :func:`seed_folders` is how every report reads a
cell: its own folder, or all its parts once every one has finished."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

from experiments import folder

PART = "-part{index}of{count}"  # one of a cell's parts=N runs: <cell>-part2of3


def part_cells(cell, count: int) -> list:
    """``cell`` as ``count`` runs of consecutive seeds (the first ``seeds % count``
    one seed longer), named ``<cell>-part<i>of<count>``: together the cell's seeds,
    each with its own seed keys (``first_seed``), so they equal the cell's run up to
    the last bits of XLA:CPU's batched kernels."""
    words = dict(w.partition("=")[::2] for w in cell.words)
    seeds = int(words["seeds"])
    if not 1 <= count <= seeds:
        raise ValueError(
            f"parts={count}: {cell.figure}/{cell.name} has {seeds} seeds; "
            f"parts is 1 to {seeds}"
        )
    if count == 1:
        return [cell]
    out = []
    first = int(words.get("first_seed", 0))
    for index in range(count):
        size = seeds // count
        if index < seeds % count:  # the first seeds % count parts take one more
            size += 1
        own = {**words, "seeds": str(size), "first_seed": str(first)}
        name = cell.name + PART.format(index=index + 1, count=count)
        words_of_part = tuple(f"{k}={v}" for k, v in own.items())
        out.append(dataclasses.replace(cell, name=name, words=words_of_part))
        first += size
    return out


def part_counts(path: Path) -> list[int]:
    """The N of every ``parts=N`` run begun for the cell whose folder is ``path``."""
    pattern = re.compile(re.escape(path.name) + r"-part\d+of(\d+)")
    counts = set()
    for part in path.parent.glob(path.name + "-part*of*"):
        match = pattern.fullmatch(part.name)
        if match:
            counts.add(int(match.group(1)))
    return sorted(counts)


def _parts_of(path: Path, count: int) -> list[Path]:
    return [
        path.with_name(path.name + PART.format(index=i, count=count))
        for i in range(1, count + 1)
    ]


def seed_folders(path: Path) -> list[Path]:
    """The folders holding the seeds of the cell whose folder is ``path``, once they
    have finished: ``[path]`` when it holds a finished run; else, in seed order, the
    parts of a ``parts=N`` run (:func:`part_cells`) once all N have finished (the
    smallest such N); else ``[]``."""
    if (path / folder.SUMMARY).is_file():
        return [path]
    for count in part_counts(path):
        parts = _parts_of(path, count)
        if all((p / folder.SUMMARY).is_file() for p in parts):
            return parts
    return []
