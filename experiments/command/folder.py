"""The output folder: what is in it and whether a plan may continue it (:func:`inspect`,
the one owner of the resume decision), its lock, its checkpoints and its result files.

Files in ``out``:

* ``config.json``: the resolved config of every run, written when the command starts
  (:meth:`experiments.command.plan.RunPlan.config`); read back strictly
  (:func:`saved_config`), so a folder written to another schema is refused, naming
  the field;
* ``checkpoint.npz`` (one run) or ``checkpoint-run{i}.npz`` (several runs):
  ``Run.snapshot()`` and the run's config, replaced atomically after the warm-up and
  after every chunk; once the run is finished, without the replay buffer unless
  ``keep_buffer=true`` (the trained agents stay: :mod:`experiments.command.trained`);
* with ``K > 1`` processes (``jax.distributed``), each process ``I`` saves its own
  points instead, in ``checkpoint[-run{i}].p{I}of{K}.step{N}.npz`` at env step ``N``.
  It deletes its older files only once every process has saved step ``N`` (a barrier),
  so the newest step that every process holds is always whole: a resume takes that
  one. A finished run's agents are gathered into ``checkpoint[-run{i}].npz`` by
  process 0, as with one process;
* ``metrics.npz``, ``curves.png`` and then ``summary.json``, written once at the end
  by process 0, each atomically. ``summary.json`` is written last: a folder with
  ``summary.json`` and ``config.json`` holds a finished run, and an interrupted run
  never has one.
"""

from __future__ import annotations

import dataclasses
import fcntl
import json
import os
import re
import shutil
import zipfile
import zlib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from experiments.command.plan import Plan, RunPlan, check_config, comparable
from experiments.command.records import read_json, write_json
from ipblr_jax.harness import checkpoint, distributed, history

CONFIG = "config.json"
SUMMARY = "summary.json"
METRICS = "metrics.npz"
CURVES = "curves.png"
RESULT_FILES = (SUMMARY, METRICS, CURVES)  # summary first: it marks a finished run
# A finished run's data; its curves.png, a drawing of metrics.npz, is checked whole
# where it is there (the test fixtures keep only the data).
FINISHED_FILES = (CONFIG, SUMMARY, METRICS)
# Each run's arrays with leading [points, seeds] in metrics.npz (per run: run<i>/...).
SEED_ARRAYS = (
    "episode_return",
    "episode_length",
    "episode_end_step",
    "episode_count",
    "loss",
    "eval_return",
    "blr_failures",
)
# Stochastic DeepSea's too: bsuite's flags per episode.
FLAG_ARRAYS = history.FLAGS
PNG_START = b"\x89PNG\r\n\x1a\n"
PNG_END = b"IEND\xaeB`\x82"


def checkpoint_path(out: Path, index: int, num_runs: int) -> Path:
    return out / ("checkpoint.npz" if num_runs == 1 else f"checkpoint-run{index}.npz")


_SHARD = re.compile(r"\.p(\d+)of(\d+)\.step(\d+)\.npz$")


def shard_path(
    out: Path, index: int, num_runs: int, process: int, processes: int, step: int
) -> Path:
    """Process ``process`` of ``processes``'s checkpoint of run ``index`` at
    ``step``."""
    stem = checkpoint_path(out, index, num_runs).stem
    return out / f"{stem}.p{process}of{processes}.step{step}.npz"


def shard_files(
    out: Path, index: int, num_runs: int
) -> dict[tuple[int, int, int], Path]:
    """Every per-process checkpoint of run ``index``: ``(process, processes, step)``
    to its path."""
    stem = checkpoint_path(out, index, num_runs).stem
    found = {}
    for path in out.glob(f"{stem}.p*of*.step*.npz"):
        match = _SHARD.search(path.name)
        if match and path.name[: match.start()] == stem:
            found[tuple(int(v) for v in match.groups())] = path
    return found


def own_shards(
    out: Path, index: int, num_runs: int, process: int, processes: int
) -> dict[int, Path]:
    """This process's checkpoints of run ``index``, by step."""
    return {
        step: path
        for (p, k, step), path in shard_files(out, index, num_runs).items()
        if (p, k) == (process, processes)
    }


@dataclasses.dataclass(frozen=True)
class FolderState:
    """What is in ``out`` for this plan, found before anything is written.

    Attributes:
        finished_summary: the summary of a finished run with the same config (then
            there is nothing to do), else ``None``.
        resumable: per run, whether a valid checkpoint of the same config is there.
        start_over: whether earlier checkpoints and results must be deleted first.
    """

    finished_summary: dict | None
    resumable: tuple[bool, ...]
    start_over: bool


def inspect(plan: Plan, processes: int = 1) -> FolderState:
    """Read ``out``; ``ValueError`` (one line) if it holds what this plan can't use.

    ``out`` must be a folder we may write, or one we may create. A finished run with
    another config needs ``overwrite=true``; an unfinished one whose checkpoints hold
    another config (the budget aside), or were saved by another number of
    ``processes``, needs ``resume=false``; a corrupt checkpoint is named. With several
    processes, process 0 calls this and looks at its own checkpoints; ``resumable``
    then says only that it has one (the processes agree on the step later).
    """
    out, options = plan.out, plan.options
    check_writable(out)
    nothing = FolderState(None, (False,) * len(plan.runs), start_over=False)
    if not out.exists():
        return nothing
    if options.overwrite:
        return dataclasses.replace(nothing, start_over=True)
    try:
        check_whole(out)
    except ValueError as error:
        raise ValueError(
            f"{error}; move the folder away, or pass overwrite=true to replace it"
        ) from None
    config = plan.config()
    saved = saved_config(out)
    if saved is not None and (out / SUMMARY).exists():
        summary = finished_summary(out, saved, config)
        return dataclasses.replace(nothing, finished_summary=summary)
    if not options.resume:
        return dataclasses.replace(nothing, start_over=True)
    if saved is not None and any(out.glob("checkpoint*.npz")):
        check_unfinished(out, saved, config)
    runs = config["runs"]
    resumable = [
        resumable_run(out, i, run, len(runs), processes) for i, run in enumerate(runs)
    ]
    return FolderState(None, tuple(resumable), start_over=False)


def looks_finished(out: Path) -> bool:
    """Whether ``out`` holds a finished run's files, or what is left of them: its
    ``summary.json``, or a result file beside no checkpoint (a run stopped while
    writing its results keeps its checkpoint, and finishes again from it)."""
    if (out / SUMMARY).exists():
        return True
    results = any((out / name).exists() for name in RESULT_FILES)
    return results and not any(out.glob("checkpoint*.npz"))


def check_whole(out: Path) -> None:
    """``ValueError`` (one line naming the file) if ``out`` looks finished
    (:func:`looks_finished`) and one of its files is missing, does not parse, or
    does not have the shapes its ``config.json`` implies; reads, writes nothing."""
    if not looks_finished(out):
        return
    for name in FINISHED_FILES:
        if not (out / name).is_file():
            raise ValueError(f"{out / name} is missing from a finished run")
    config = read_json(out / CONFIG)
    try:
        check_config(config)
    except ValueError as error:
        raise ValueError(f"{out / CONFIG} cannot be read: {error}") from None
    runs = [RunPlan.from_config(run) for run in config["runs"]]
    _check_summary(out / SUMMARY, runs)
    _check_metrics(out / METRICS, runs)
    if (out / CURVES).exists():
        _check_png(out / CURVES)


def check_tree(root: Path) -> None:
    """:func:`check_whole` on every folder under ``root`` (``root`` included)."""
    if not root.is_dir():
        return
    found = {path.parent for name in RESULT_FILES for path in root.rglob(name)}
    for out in sorted(found):
        check_whole(out)


def _check_summary(path: Path, runs: Sequence[RunPlan]) -> None:
    """``ValueError`` unless ``path`` holds every point of ``runs``, in order, each
    with a value per seed."""
    summary = read_json(path)
    expected = [
        (i, h, run.spec.seeds)
        for i, run in enumerate(runs)
        for h in range(len(run.hparams))
    ]
    try:
        found = [
            (p["run"], p["point"], len(p["per_seed"]["final_return"]))
            for p in summary["points"]
        ]
        whole = len(summary["runs"]) == len(runs) and found == expected
    except (KeyError, TypeError):
        whole = False
    if not whole:
        raise ValueError(f"{path} does not hold the points and seeds of its config")


def _check_metrics(path: Path, runs: Sequence[RunPlan]) -> None:
    """``ValueError`` unless every array of ``path`` reads, and each run's per-seed
    arrays are ``[points, seeds]`` at the front."""
    try:
        with np.load(path) as data:
            arrays = {name: data[name] for name in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as error:
        raise ValueError(f"{path} cannot be read ({error})") from None
    for i, run in enumerate(runs):
        prefix = f"run{i}/" if len(runs) > 1 else ""
        shape = (len(run.hparams), run.spec.seeds)
        flagged = getattr(run.static.env.options, "stochastic", False)
        for name in SEED_ARRAYS + (FLAG_ARRAYS if flagged else ()):
            array = arrays.get(prefix + name)
            if array is None or array.shape[:2] != shape:
                raise ValueError(
                    f"{path}: {prefix + name} is not an array of [points, seeds] = "
                    f"{list(shape)}"
                )


def _check_png(path: Path) -> None:
    data = path.read_bytes()
    if not (data.startswith(PNG_START) and data.endswith(PNG_END)):
        raise ValueError(f"{path} is not a whole PNG image")


def saved_config(out: Path) -> dict | None:
    """``out``'s ``config.json``, or None when there is none; ``ValueError`` (one line
    naming the file and the field) unless every run in it parses strictly
    (:func:`experiments.command.plan.check_config`)."""
    path = out / CONFIG
    if not path.exists():
        return None
    config = read_json(path)
    try:
        check_config(config)
    except ValueError as error:
        raise ValueError(
            f"{path} cannot be read: {error}; move the folder away, or pass "
            "overwrite=true to replace it"
        ) from None
    return config


def finished_summary(out: Path, saved: Mapping, config: Mapping) -> dict:
    """The summary of ``out``'s finished run; ``ValueError`` unless it is ``config``."""
    old = {k: saved.get(k) for k in config}
    if old == config:
        return read_json(out / SUMMARY)
    raise ValueError(
        f"out {str(out)!r} holds a finished run with another config "
        f"({describe_difference(old, config)}); pass overwrite=true to replace it, "
        "or choose another out"
    )


def check_unfinished(out: Path, saved: Mapping, config: Mapping) -> None:
    """``ValueError`` unless ``out``'s unfinished run is ``config`` (budget aside)."""
    difference = budgetless_difference({k: saved.get(k) for k in config}, config)
    if difference is not None:
        raise ValueError(
            f"out {str(out)!r} holds an unfinished run with another config "
            f"({difference}); pass resume=false "
            "to start over, or choose another out"
        )


def resumable_run(
    out: Path, index: int, run: Mapping, num_runs: int, processes: int
) -> bool:
    """Whether run ``index`` (its config ``run``) has a checkpoint to resume from;
    ``ValueError`` if that checkpoint holds another run or is corrupt."""
    path = _layout_checkpoint(out, index, num_runs, processes)
    if path is None:
        return False
    saved = load_checkpoint(path)[1]
    try:
        RunPlan.from_config(saved)
    except ValueError as error:
        raise ValueError(
            f"checkpoint {path} holds a config that cannot be read ({error}); pass "
            "resume=false to start over, or choose another out"
        ) from None
    difference = budgetless_difference(saved, run)
    if difference is not None:
        raise ValueError(
            f"checkpoint {path} holds another config ({difference}); "
            "pass resume=false to start over, or choose another out"
        )
    return True


def budgetless_difference(old: Mapping, new: Mapping) -> str | None:
    """How two configs differ, the budget aside (None: they do not)."""
    old, new = comparable(old), comparable(new)
    return None if old == new else describe_difference(old, new)


def describe_difference(old: Mapping[str, Any], new: Mapping[str, Any]) -> str:
    """The first few keys on which two configs differ, as ``key: old -> new``."""
    diffs: list[str] = []

    def walk(a: Any, b: Any, path: str) -> None:
        if isinstance(a, Mapping) and isinstance(b, Mapping):
            for key in sorted(set(a) | set(b)):
                walk(a.get(key), b.get(key), f"{path}.{key}" if path else str(key))
        elif isinstance(a, list) and isinstance(b, list) and len(a) == len(b):
            for i, (x, y) in enumerate(zip(a, b, strict=True)):
                walk(x, y, f"{path}[{i}]")
        elif a != b:
            diffs.append(f"{path}: {_short(a)} -> {_short(b)}")

    walk(old, new, "")
    shown = ", ".join(diffs[:3])
    return shown + (f" (and {len(diffs) - 3} more)" if len(diffs) > 3 else "")


def resume_checkpoint(
    out: Path, index: int, num_runs: int, resumable: bool, process: int, processes: int
) -> Path | None:
    """The checkpoint process ``process`` of ``processes`` resumes run ``index`` from.

    One process: the plain checkpoint, if ``resumable`` (:func:`inspect`). Several
    (every process calls this): the plain one if there (a finished run's agents),
    else this process's file of the newest step that every process holds; its files
    of other steps are deleted (a step that not every process reached is not whole).
    """
    plain = checkpoint_path(out, index, num_runs)
    if processes == 1:
        return plain if resumable else None
    if distributed.any_process(plain.exists()):
        return plain
    mine = own_shards(out, index, num_runs, process, processes)
    newest = np.full(8, -1, np.int64)  # a few steps are at most ever there
    steps = sorted(mine)[-len(newest) :]
    newest[: len(steps)] = steps
    everyone = distributed.all_values(newest)
    step = newest_common_step(row[row >= 0].tolist() for row in everyone)
    for old_step, old in mine.items():
        if old_step != step:
            old.unlink(missing_ok=True)
    return None if step is None else mine[step]


def newest_common_step(steps_by_process) -> int | None:
    """The newest step whose checkpoint every process holds (``None``: none is).

    By the save rule (older files go only after a barrier), that step is whole: a
    step some process lacks was being saved when the run stopped.
    """
    common = set.intersection(*(set(steps) for steps in steps_by_process))
    return max(common) if common else None


def _layout_checkpoint(
    out: Path, index: int, num_runs: int, processes: int
) -> Path | None:
    """The newest checkpoint of run ``index`` that process 0 of ``processes`` would
    resume from; ``ValueError`` if the checkpoints there were saved by another number
    of processes. The plain checkpoint is a finished run's agents when several
    processes wrote it (they never keep the buffer); a 1-process checkpoint with its
    buffer is refused later, by its layout."""
    plain = checkpoint_path(out, index, num_runs)
    layouts = {k for (_, k, _) in shard_files(out, index, num_runs)}
    if plain.exists() and processes == 1:
        layouts.add(1)
    others = sorted(layouts - {processes})
    if others:
        raise ValueError(
            f"out {str(out)!r} holds checkpoints saved by {others[0]} process(es), and "
            f"this command runs {processes}: rerun it with num_processes={others[0]} "
            "to resume, or pass resume=false to start over"
        )
    if plain.exists() or processes == 1:
        return plain if plain.exists() else None
    steps = own_shards(out, index, num_runs, 0, processes)
    return steps[max(steps)] if steps else None


def check_writable(out: Path) -> None:
    """``ValueError`` unless ``out`` is a writable folder or can be created as one."""
    try:
        if out.exists():
            if not out.is_dir():
                raise ValueError(f"out {str(out)!r} exists and is not a folder")
            if not os.access(out, os.W_OK | os.X_OK):
                raise ValueError(f"out {str(out)!r} is not writable")
            return
        parent = _first_missing(out).parent
    except OSError as error:  # a name too long, a loop of links, ...
        raise ValueError(f"out {str(out)!r} cannot be used: {error.strerror}") from None
    if not parent.is_dir():
        raise ValueError(
            f"cannot create out {str(out)!r}: {str(parent)!r} is not a folder"
        )
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(
            f"cannot create out {str(out)!r}: {str(parent)!r} is not writable"
        )


def prepare(plan: Plan, state: FolderState, command: Sequence[str]) -> IO:
    """Create and lock ``out``, delete what must go, and write ``config.json``.

    Returns the open lock file: ``out`` is this process's until it is closed. Raises
    ``ValueError`` (one line) if another process holds ``out`` or the system refuses
    it; a folder this call created is then removed again.
    """
    out = plan.out
    created = None if out.exists() else _first_missing(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
        lock = lock_folder(out)
        for pattern in (CONFIG, *RESULT_FILES, "checkpoint*.npz"):
            checkpoint.remove_stale_temporaries(out, pattern)
        doomed = [out / name for name in RESULT_FILES]  # never a stale finished look
        if state.start_over:
            doomed += sorted(out.glob("checkpoint*.npz"))
        for path in doomed:
            path.unlink(missing_ok=True)
        write_json(out / CONFIG, {"command": list(command), **plan.config()})
    except (OSError, ValueError) as error:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        if isinstance(error, ValueError):
            raise
        raise ValueError(f"cannot write out {str(out)!r}: {error.strerror}") from None
    return lock


def _first_missing(path: Path) -> Path:
    path = path.absolute()
    while not path.parent.exists():
        path = path.parent
    return path


def lock_folder(out: Path) -> IO:
    """An exclusive lock on ``out/.lock``, so that two commands never share ``out``."""
    lock = (out / ".lock").open("a+")
    try:
        fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        lock.close()
        raise ValueError(
            f"out {str(out)!r} is in use by another running command; wait for it, or "
            "choose another out"
        ) from None
    return lock


def save_checkpoint(
    path: Path, snapshot: Mapping[str, np.ndarray], run: RunPlan
) -> None:
    checkpoint.save(path, {**snapshot, "config": np.array(json.dumps(run.config()))})


def load_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict]:
    """A checkpoint's arrays and the run config saved with it; ``ValueError`` naming
    a missing, truncated or corrupt file."""
    try:
        data = checkpoint.load(path)
    except checkpoint.CheckpointError as error:
        raise ValueError(
            f"{error}; delete it, or pass resume=false to start over"
        ) from None
    return data, json.loads(str(data.pop("config", "{}")))


def wall_seconds(summary: Mapping[str, Any]) -> float:
    """A finished folder's wall time: compile + run seconds summed over its runs."""
    return sum(r["compile_s"] + r["run_s"] for r in summary["runs"])


def write_results(
    out: Path, arrays: Mapping[str, np.ndarray], curves_png: bytes, summary: dict
) -> None:
    """``metrics.npz``, ``curves.png``, then ``summary.json`` (which marks the end)."""
    checkpoint.atomic_write(
        out / METRICS, lambda file: np.savez_compressed(file, **arrays)
    )
    checkpoint.atomic_write(out / CURVES, lambda file: file.write(curves_png))
    write_json(out / SUMMARY, summary)


def _short(value: Any) -> str:
    text = json.dumps(value)
    return text if len(text) <= 40 else text[:37] + "..."
