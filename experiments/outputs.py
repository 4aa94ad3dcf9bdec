"""The output folder: its state, checkpoints, results, the summary, curves and progress.

Files in ``out``:

* ``config.json``: the resolved config of every run, written when the command starts;
* ``checkpoint.npz`` (one run) or ``checkpoint-run{i}.npz`` (several runs):
  ``Run.snapshot()`` and the run's config, replaced atomically after the warm-up and
  after every chunk;
* ``metrics.npz``, ``curves.png`` and then ``summary.json``, written once at the end,
  each atomically. ``summary.json`` is written last: a folder with ``summary.json`` and
  ``config.json`` holds a finished run, and an interrupted run never has one.
"""

from __future__ import annotations

import dataclasses
import fcntl
import io
import json
import math
import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from experiments.cli import Plan, RunPlan, comparable, describe_difference
from ipblr_jax import checkpoint

CONFIG = "config.json"
SUMMARY = "summary.json"
METRICS = "metrics.npz"
CURVES = "curves.png"
RESULT_FILES = (SUMMARY, METRICS, CURVES)  # summary first: it marks a finished run
FINAL_WINDOW = 100  # final_return: the mean of the last 100 training episodes
BOOTSTRAP_SAMPLES = 10_000
SMOOTHING = 10  # episodes in the curves' moving average


def checkpoint_path(out: Path, index: int, num_runs: int) -> Path:
    return out / ("checkpoint.npz" if num_runs == 1 else f"checkpoint-run{index}.npz")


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


def inspect(plan: Plan) -> FolderState:
    """Read ``out``; ``ValueError`` (one line) if it holds what this plan can't use.

    A finished run with another config needs ``overwrite=true``; an unfinished one
    whose checkpoints hold another config (the budget aside) needs ``resume=false``;
    a corrupt checkpoint is named.
    """
    num_runs = len(plan.runs)
    nothing = FolderState(None, (False,) * num_runs, start_over=False)
    out = plan.out
    if not out.exists():
        return nothing
    if plan.overwrite:
        return dataclasses.replace(nothing, start_over=True)
    config = plan.config()
    old_config = _read_json(out / CONFIG) if (out / CONFIG).exists() else None
    if old_config is not None and (out / SUMMARY).exists():
        old = {k: old_config.get(k) for k in config}
        if old == config:
            return dataclasses.replace(
                nothing, finished_summary=_read_json(out / SUMMARY)
            )
        raise ValueError(
            f"out {str(out)!r} holds a finished run with another config "
            f"({describe_difference(old, config)}); pass overwrite=true to replace it, "
            "or choose another out"
        )
    if not plan.resume:
        return dataclasses.replace(nothing, start_over=True)
    if old_config is not None and any(out.glob("checkpoint*.npz")):
        old = comparable({k: old_config.get(k) for k in config})
        if old != comparable(config):
            raise ValueError(
                f"out {str(out)!r} holds an unfinished run with another config "
                f"({describe_difference(old, comparable(config))}); pass resume=false "
                "to start over, or choose another out"
            )
    paths = [checkpoint_path(out, i, num_runs) for i in range(num_runs)]
    resumable = []
    for path, run in zip(paths, plan.runs, strict=True):
        if not path.exists():
            resumable.append(False)
            continue
        try:
            data = checkpoint.load(path)
        except checkpoint.CheckpointError as error:
            raise ValueError(
                f"{error}; delete it, or pass resume=false to start over"
            ) from None
        saved = json.loads(str(data.get("config", "{}")))
        if comparable(saved) != comparable(run.config()):
            difference = describe_difference(
                comparable(saved), comparable(run.config())
            )
            raise ValueError(
                f"checkpoint {path} holds another config ({difference}); "
                "pass resume=false to start over, or choose another out"
            )
        resumable.append(True)
    return FolderState(None, tuple(resumable), start_over=False)


def prepare(plan: Plan, state: FolderState, command: Sequence[str]) -> IO:
    """Create and lock ``out``, delete what must go, and write ``config.json``.

    Returns the open lock file: ``out`` is this process's until it is closed. Raises
    ``ValueError`` if another process holds ``out``.
    """
    out = plan.out
    out.mkdir(parents=True, exist_ok=True)
    lock = lock_folder(out)
    for pattern in (CONFIG, *RESULT_FILES, "checkpoint*.npz"):
        checkpoint.remove_stale_temporaries(out, pattern)
    doomed = [
        out / name for name in RESULT_FILES
    ]  # never a stale finished-looking file
    if state.start_over:
        doomed += sorted(out.glob("checkpoint*.npz"))
    for path in doomed:
        path.unlink(missing_ok=True)
    write_json(out / CONFIG, {"command": list(command), **plan.config()})
    return lock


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


def load_checkpoint(path: Path) -> dict[str, np.ndarray]:
    data = checkpoint.load(path)
    data.pop("config", None)
    return data


def write_json(path: Path, value: Any) -> None:
    text = json.dumps(_jsonable(value), indent=2, allow_nan=False) + "\n"
    checkpoint.atomic_write(path, lambda file: file.write(text.encode()))


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise ValueError(f"{path} cannot be read ({error}); move it away") from None


@dataclasses.dataclass
class RunResult:
    """A finished run's metrics (leading ``[H, S]``) and timings."""

    metrics: dict[str, np.ndarray]
    steps: int
    compile_s: float
    run_s: float
    steps_per_s: float


def write_results(plan: Plan, results: Sequence[RunResult]) -> dict:
    """``metrics.npz``, ``curves.png``, then ``summary.json``; returns the summary."""
    out = plan.out
    arrays = metrics_arrays(plan.runs, results)
    checkpoint.atomic_write(out / METRICS, lambda file: np.savez(file, **arrays))
    image = plot_curves(plan.runs, results, title=plan.env_id)
    checkpoint.atomic_write(out / CURVES, lambda file: file.write(image))
    summary = summarize(plan, results)
    write_json(out / SUMMARY, summary)
    return summary


def metrics_arrays(
    runs: Sequence[RunPlan], results: Sequence[RunResult]
) -> dict[str, np.ndarray]:
    """One flat dict: each run's metrics, its ``hparams/<name>`` grid ``[H]`` and point
    labels, prefixed ``run{i}/`` when there are several runs; ``labels`` ``[R]``."""
    arrays: dict[str, np.ndarray] = {"labels": np.array([run.label for run in runs])}
    for i, (run, result) in enumerate(zip(runs, results, strict=True)):
        prefix = f"run{i}/" if len(runs) > 1 else ""
        entries = dict(result.metrics)
        for name in run.hparams[0]._fields:
            values = [getattr(hp, name) for hp in run.hparams]
            entries[f"hparams/{name}"] = np.array(values, np.float64)
        entries["point_labels"] = np.array(run.point_labels())
        arrays.update({prefix + k: np.asarray(v) for k, v in entries.items()})
    return arrays


def summarize(plan: Plan, results: Sequence[RunResult]) -> dict:
    """Per seed and over seeds (mean, std, 95% bootstrap CI), for every point."""
    points = []
    runs = []
    for i, (run, result) in enumerate(zip(plan.runs, results, strict=True)):
        m = result.metrics
        num_points, seeds = m["episode_count"].shape
        failures_total = int(m["blr_failures"].sum())
        runs.append(
            {
                "label": run.label,
                "points": num_points,
                "steps": result.steps,
                "steps_per_s": result.steps_per_s,
                "compile_s": result.compile_s,
                "run_s": result.run_s,
                "blr_failures": failures_total,
            }
        )
        for h, label in enumerate(run.point_labels()):
            per_seed = {
                "final_return": [
                    _final_return(m["episode_return"][h, s], m["episode_count"][h, s])
                    for s in range(seeds)
                ],
                "eval_return": [
                    float(m["eval_return"][h, s, -1])
                    if m["eval_return"].shape[-1]
                    else math.nan
                    for s in range(seeds)
                ],
                "episodes": [int(v) for v in m["episode_count"][h]],
                "steps": [result.steps] * seeds,
                "blr_failures": [int(v) for v in m["blr_failures"][h]],
            }
            point = {"label": label, "run": i, "point": h}
            point["hparams"] = run.hparams[h]._asdict()
            point["per_seed"] = per_seed
            for name in ("final_return", "eval_return", "episodes", "steps"):
                point[name] = aggregate(per_seed[name])
            point["steps_per_s"] = result.steps_per_s  # of the whole compiled call
            point["compile_s"] = result.compile_s
            point["blr_failures"] = int(sum(per_seed["blr_failures"]))
            points.append(point)
    return {
        "env_id": plan.env_id,
        "out": str(plan.out),
        "final_return_window": FINAL_WINDOW,
        "blr_failures": sum(run["blr_failures"] for run in runs),
        "runs": runs,
        "points": points,
    }


def aggregate(values: Sequence[float]) -> dict:
    """Mean, std (ddof 1) and a 95% percentile-bootstrap CI over seeds; NaNs dropped."""
    x = np.asarray([v for v in values if v is not None], np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return {"mean": None, "std": None, "ci95": [None, None], "n": 0}
    low, high = bootstrap_ci(x[None, :])
    return {
        "mean": float(x.mean()),
        "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "ci95": [float(low[0]), float(high[0])],
        "n": int(x.size),
    }


def bootstrap_ci(
    x: np.ndarray, samples: int = BOOTSTRAP_SAMPLES, seed: int = 0
) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap of the mean over seeds: ``x`` ``[X, S]`` -> two ``[X]``.

    NaN entries are left out of each resample's mean (seeds with no value there).
    """
    rng = np.random.default_rng(seed)
    index = rng.integers(0, x.shape[1], size=(samples, x.shape[1]))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        means = np.nanmean(x[:, index], axis=-1)  # [X, samples]
        low, high = np.nanpercentile(means, [2.5, 97.5], axis=-1)
    return low, high


def _final_return(returns: np.ndarray, count: int) -> float:
    window = returns[: int(count)][-FINAL_WINDOW:]
    return float(np.mean(window)) if window.size else math.nan


def format_table(summary: Mapping[str, Any]) -> str:
    """One row per run and sweep point."""
    header = (
        f"{'point':28s} {'final_return mean+-std [95% CI]':>34s} {'eval':>8s} "
        f"{'episodes':>8s} {'steps':>9s} {'steps/s':>9s} {'compile':>8s} "
        f"{'blr_fail':>8s}"
    )
    width = max([28] + [len(point["label"]) for point in summary["points"]])
    header = f"{'point':{width}s}" + header[28:]
    rows = [header, "-" * len(header)]
    for point in summary["points"]:
        final = point["final_return"]
        if final["mean"] is None:
            final_text = "n/a"
        else:
            low, high = final["ci95"]
            final_text = (
                f"{final['mean']:.1f}+-{final['std']:.1f} [{low:.1f}, {high:.1f}]"
            )
        rows.append(
            f"{point['label']:{width}s} {final_text:>34s} "
            f"{_num(point['eval_return']['mean']):>8s} "
            f"{_num(point['episodes']['mean'], 0):>8s} "
            f"{_num(point['steps']['mean'], 0):>9s} {point['steps_per_s']:9.0f} "
            f"{point['compile_s']:7.1f}s {point['blr_failures']:8d}"
        )
    return "\n".join(rows)


def _num(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


def plot_curves(
    runs: Sequence[RunPlan], results: Sequence[RunResult], title: str = ""
) -> bytes:
    """Return against episodes and against env steps: mean and 95% bootstrap band over
    seeds, one line per run and sweep point; the PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figure, (by_episode, by_step) = plt.subplots(1, 2, figsize=(12, 4.5))
    for run, result in zip(runs, results, strict=True):
        m = result.metrics
        for h, label in enumerate(run.point_labels()):
            counts = m["episode_count"][h]
            smooth = [
                _moving_average(m["episode_return"][h, s, :c])
                for s, c in enumerate(counts)
            ]
            common = int(counts.min())
            if common > 0:
                x = np.arange(1, common + 1)
                y = np.stack([s[:common] for s in smooth], axis=1)  # [E, S]
                _line(by_episode, x, y, label)
            ends = [m["episode_end_step"][h, s, :c] for s, c in enumerate(counts)]
            if common > 1:
                first = max(int(e[0]) for e in ends)
                last = min(int(e[-1]) for e in ends)
                if last > first:
                    grid = np.linspace(first, last, 200)
                    y = np.stack(
                        [
                            np.interp(grid, e, s)
                            for e, s in zip(ends, smooth, strict=True)
                        ],
                        axis=1,
                    )
                    _line(by_step, grid, y, label)
    by_episode.set(xlabel="episode", ylabel=f"return ({SMOOTHING}-episode moving mean)")
    by_step.set(xlabel="env steps", ylabel=f"return ({SMOOTHING}-episode moving mean)")
    for axes in (by_episode, by_step):
        axes.grid(alpha=0.3)
        if axes.lines:
            axes.legend(fontsize="small")
    figure.suptitle(f"{title}: training return, mean and 95% bootstrap band over seeds")
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return buffer.getvalue()


def _moving_average(x: np.ndarray, window: int = SMOOTHING) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes (fewer at the start)."""
    total = np.cumsum(np.asarray(x, np.float64))
    shifted = np.concatenate([np.zeros(window), total])[: len(total)]
    return (total - shifted) / np.minimum(np.arange(1, len(x) + 1), window)


def _line(axes, x: np.ndarray, y: np.ndarray, label: str) -> None:
    low, high = bootstrap_ci(y, samples=1000)
    (line,) = axes.plot(x, y.mean(axis=1), label=label, lw=1.5)
    axes.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)


class ProgressLine:
    """A short progress line on ``stream``: rewritten in place on a terminal (``\\r``),
    one plain line per chunk otherwise."""

    def __init__(self, stream: IO[str] | None = None):
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.open = False

    def update(self, prefix: str, run) -> None:
        """``run``: a :class:`ipblr_jax.runner.Run` after a chunk."""
        p = run.progress()
        per_point = p.steps_per_s / max(run.num_points, 1)
        remaining = max(p.total_steps - p.steps, 0) / max(per_point, 1e-9)
        bound = "<=" if run.spec.episodes else ""
        episodes = f"{p.episodes_min}" + (
            f"/{run.spec.episodes}" if run.spec.episodes else ""
        )
        text = (
            f"{prefix}step {p.steps}/{p.total_steps} | episodes {episodes} | "
            f"return {p.recent_return:.1f} | {p.steps_per_s:.0f} steps/s | "
            f"ETA {bound}{_duration(remaining)}"
        )
        if self.tty:
            self.stream.write("\r" + text + "\x1b[K")
            self.open = True
        else:
            self.stream.write(text + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        self.end()
        self.stream.write(text + "\n")
        self.stream.flush()

    def end(self) -> None:
        if self.open:
            self.stream.write("\n")
            self.stream.flush()
            self.open = False


def _duration(seconds: float) -> str:
    seconds = int(round(seconds))
    if seconds < 60:
        return f"{seconds}s"
    if seconds < 3600:
        return f"{seconds // 60}m{seconds % 60:02d}s"
    return f"{seconds // 3600}h{seconds % 3600 // 60:02d}m"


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
