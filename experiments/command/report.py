"""Results of finished runs: summary statistics, tables, and the metrics file's arrays.

Intervals over seeds are rliable's (Agarwal et al., 2021): a stratified bootstrap
(over seeds, the one task being the point) of the mean and of the interquartile mean
(IQM), 95% percentile intervals, computed vectorized to the same bits
(:func:`_bootstrap`). Intervals over fewer than :data:`ROUGH_BELOW` seeds are marked
rough: they are printed with a ``~``, and ``rough`` is true in ``summary.json``.

A comparison of two sets of seeds is rliable's probability of improvement ``P(X > Y)``
with a 95% stratified-bootstrap CI (:func:`compare`).

The Markdown table of finished run folders (:func:`markdown_rows`) is what
``python -m experiments.report OUT [OUT ...]`` prints (:mod:`experiments.report`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import importlib.metadata
import math
import os
import platform
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from experiments.command.plan import Plan, RunPlan
from ipblr_jax.harness.history import FLAGS, bad_episodes, learning_time_of

FINAL_WINDOW = 100  # final_return: the mean of the last 100 training episodes
BOOTSTRAP_REPS = 10_000
COMPARE_REPS = 2000  # bootstrap resamples of a probability of improvement
ROUGH_BELOW = 10  # seeds


@dataclasses.dataclass
class RunResult:
    """A finished run's metrics (leading ``[H, S]``) and timings."""

    metrics: dict[str, np.ndarray]
    steps: int
    compile_s: float
    run_s: float
    steps_per_s: float


def with_refit_failures(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """``metrics`` with ``blr_failures [H, S]``: each seed's rejected non-finite
    refits, from the refit metric ``failed`` of an agent that reports it (the BLR
    head's), 0 for an agent that never refits."""
    seeds = metrics["episode_count"].shape
    if "failed" in metrics:
        failures = metrics["failed"].sum(axis=-1).astype(np.int32)
    else:
        failures = np.zeros(seeds, np.int32)
    return {**metrics, "blr_failures": failures}


def interval(values: Sequence[float], reps: int = BOOTSTRAP_REPS) -> dict:
    """Mean, std (ddof 1), IQM and their 95% stratified-bootstrap CIs over seeds
    (rliable's); NaNs are dropped, and ``rough`` says fewer than 10 seeds remain."""
    x = np.asarray([v for v in values if v is not None], np.float64)
    x = x[np.isfinite(x)]
    if x.size == 0:
        none = dict(mean=None, std=None, ci95=[None] * 2, iqm=None, iqm_ci95=[None] * 2)
        return none | {"n": 0, "rough": True}
    point, (low, high) = _bootstrap(x[:, None], _mean_and_iqm, reps)
    return {
        "mean": float(point[0]),
        "std": float(x.std(ddof=1)) if x.size > 1 else 0.0,
        "ci95": [float(low[0]), float(high[0])],
        "iqm": float(point[1]),
        "iqm_ci95": [float(low[1]), float(high[1])],
        "n": int(x.size),
        "rough": bool(x.size < ROUGH_BELOW),
    }


def band(y: np.ndarray, reps: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """Pointwise 95% bootstrap band of the mean over seeds: ``y [X, S]`` -> two
    ``[X]``."""
    _, (low, high) = _bootstrap(y.T, _task_means, reps)
    return low, high


def _mean_and_iqm(resamples: np.ndarray) -> np.ndarray:
    """rliable's ``aggregate_mean`` and ``aggregate_iqm`` of each ``[runs, tasks]``
    resample: ``[R, runs, tasks] -> [R, 2]``."""
    from scipy import stats

    flat = resamples.reshape(len(resamples), -1)
    mean = np.mean(np.mean(resamples, axis=1), axis=-1)
    return np.stack([mean, stats.trim_mean(flat, proportiontocut=0.25, axis=1)], -1)


def _task_means(resamples: np.ndarray) -> np.ndarray:
    """The mean over runs of each task: ``[R, runs, tasks] -> [R, tasks]``."""
    return resamples.mean(axis=1)


@contextlib.contextmanager
def seeded_numpy(seed: int = 0):
    """NumPy's global RNG seeded for the block, then restored: rliable's
    StratifiedBootstrap draws its indices from ``np.random`` and ignores the
    ``random_state`` it is given, so without this every report's CIs would differ."""
    state = np.random.get_state()
    np.random.seed(seed)
    try:
        yield
    finally:
        np.random.set_state(state)


def _bootstrap(scores: np.ndarray, statistic, reps: int, size: float = 0.95):
    """rliable's stratified bootstrap (over runs, within each task) of ``statistic``
    on ``scores [runs, tasks]``, with its 95% percentile interval, vectorized.

    rliable's ``get_interval_estimates`` calls the statistic once per resample in
    Python (seconds per interval at 10,000 resamples). This draws the same resamples,
    from the same seeded ``np.random`` stream (one ``choice(runs, scores.shape)`` per
    resample, as its ``StratifiedBootstrap.update_indices`` does), computes
    ``statistic`` on a block of them at once (``[R, runs, tasks] -> [R, k]``) and takes
    the percentiles as arch's ``conf_int`` does (``np.percentile`` of each column), so
    the numbers are rliable's, bit for bit (tested against it). One run, or runs all
    equal: every resample is ``scores`` itself, so the interval is the point, without
    resampling."""
    point = statistic(scores[None])[0]
    if scores.shape[0] < 2 or bool((scores == scores[:1]).all()):
        return point, (point, point)
    runs, tasks = scores.shape
    block = max(1, min(reps, 2**22 // scores.size))  # at most ~32 MB of resamples
    values = []
    with seeded_numpy():
        for start in range(0, reps, block):
            count = min(block, reps - start)
            rows = np.random.choice(runs, (count, runs, tasks), replace=True)
            values.append(statistic(scores[rows, np.arange(tasks)]))
    values = np.concatenate(values)  # [reps, k]
    alpha = (1.0 - size) / 2
    percentiles = [100 * alpha, 100 * (1.0 - alpha)]
    low, high = np.percentile(values, percentiles, axis=0)
    return point, (low, high)


def compare(
    x: np.ndarray, y: np.ndarray, lower_is_better: bool = False, reps=COMPARE_REPS
) -> dict:
    """P(X better than Y) over seeds with its 95% CI, and the outcome: ``better``
    when the CI lies above 0.5, ``worse`` when below, else ``tie``."""
    from rliable import library, metrics

    if lower_is_better:
        x, y = -x, -y
    with warnings.catch_warnings(), seeded_numpy():
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = library.get_interval_estimates(
            {"pair": (x[:, None], y[:, None])},
            metrics.probability_of_improvement,
            reps=reps,
            random_state=np.random.RandomState(0),
        )
    low, high = np.ravel(ci["pair"]).astype(float)
    if low > 0.5:
        outcome = "better"
    elif high < 0.5:
        outcome = "worse"
    else:
        outcome = "tie"
    poi = float(np.ravel(point["pair"])[0])
    return {"poi": poi, "ci": [float(low), float(high)], "outcome": outcome}


def final_return(returns: np.ndarray, count: int) -> float:
    window = returns[: int(count)][-FINAL_WINDOW:]
    return float(np.mean(window)) if window.size else math.nan


def metrics_arrays(
    runs: Sequence[RunPlan], results: Sequence[RunResult]
) -> dict[str, np.ndarray]:
    """One flat dict: each run's metrics, its ``hparams/<name>`` grid ``[H]`` and point
    labels, prefixed ``run{i}/`` when there are several runs; ``labels`` ``[R]``."""
    arrays: dict[str, np.ndarray] = {"labels": np.array([run.label for run in runs])}
    for i, (run, result) in enumerate(zip(runs, results, strict=True)):
        prefix = f"run{i}/" if len(runs) > 1 else ""
        entries = dict(result.metrics)
        points = [hp.flat() for hp in run.hparams]
        for name in points[0]:  # lr, gamma and the agent's own
            values = [point[name] for point in points]
            entries[f"hparams/{name}"] = np.array(values, np.float64)
        entries["point_labels"] = np.array(run.point_labels())
        arrays.update({prefix + k: np.asarray(v) for k, v in entries.items()})
    return arrays


def summarize(plan: Plan, results: Sequence[RunResult]) -> dict:
    """Per seed and over seeds (mean, std, IQM, 95% CIs), for every point."""
    points = []
    runs = []
    for i, (run, result) in enumerate(zip(plan.runs, results, strict=True)):
        m = result.metrics
        num_points, seeds = m["episode_count"].shape
        runs.append(
            {
                "label": run.label,
                "points": num_points,
                "steps": result.steps,
                "steps_per_s": result.steps_per_s,
                "compile_s": result.compile_s,
                "run_s": result.run_s,
                "blr_failures": int(m["blr_failures"].sum()),
            }
        )
        has_eval = m["eval_return"].shape[-1] > 0
        for h, label in enumerate(run.point_labels()):
            if has_eval:
                evals = [float(m["eval_return"][h, s, -1]) for s in range(seeds)]
            else:
                evals = [math.nan] * seeds
            per_seed = {
                "final_return": [
                    final_return(m["episode_return"][h, s], m["episode_count"][h, s])
                    for s in range(seeds)
                ],
                "eval_return": evals,
                "episodes": [int(v) for v in m["episode_count"][h]],
                **_learning_times(run, m, h, seeds),
                "steps": [result.steps] * seeds,
                "blr_failures": [int(v) for v in m["blr_failures"][h]],
                "diverged_step": diverged_steps(m["loss"][h], m["block_step"]),
            }
            point = {"label": label, "run": i, "point": h}
            point["hparams"] = run.hparams[h].flat()  # lr, gamma, the agent's own
            point["per_seed"] = per_seed
            for name in ("final_return", "eval_return", "episodes", "steps"):
                point[name] = interval(per_seed[name])
            point["steps_per_s"] = result.steps_per_s  # of the whole compiled call
            point["compile_s"] = result.compile_s
            point["blr_failures"] = int(sum(per_seed["blr_failures"]))
            point["diverged"] = sum(v is not None for v in per_seed["diverged_step"])
            points.append(point)
    return {
        "env_id": plan.env_id,
        "out": str(plan.out),
        "final_return_window": FINAL_WINDOW,
        "blr_failures": sum(run["blr_failures"] for run in runs),
        "machine": machine(),
        "runs": runs,
        "points": points,
    }


PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "gymnax", "numpy")


def machine() -> dict:
    """What a run's wall time and numerics depend on: the JAX backend and device,
    the CPU, and the versions of the packages the training program runs on."""
    import jax

    def version(name: str) -> str | None:
        try:
            return importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            return None

    return {
        "backend": jax.default_backend(),
        "device_kind": str(jax.local_devices()[0].device_kind),
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(),
        "python": platform.python_version(),
        "packages": {name: version(name) for name in PACKAGES},
    }


def _cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo`` on Linux, else ``platform``)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def diverged_steps(loss: np.ndarray, block_step: np.ndarray) -> list[int | None]:
    """Per seed (``loss [S, B]``), the env step of the first block whose mean TD loss
    is not finite (``None``: it stayed finite). Under ``nonfinite=stop`` a run ends at
    such a block; under ``record`` that seed ran on with a NaN network."""
    bad = ~np.isfinite(loss)
    return [int(block_step[row.argmax()]) if row.any() else None for row in bad]


def _learning_times(run: RunPlan, m, h: int, seeds: int) -> dict:
    """``learning_time`` per seed (None: not solved) when the run has a solve rule,
    its bad episodes by :func:`ipblr_jax.harness.history.bad_episodes`; where the run
    recorded bsuite's flags (stochastic DeepSea) also ``final_treasure``, the
    fraction of the last ``FINAL_WINDOW`` episodes that reached the treasure."""
    out = {}
    flagged = FLAGS[0] in m
    if run.spec.solve_return is not None:
        times = []
        for s in range(seeds):
            count = m["episode_count"][h, s]
            flags = m[FLAGS[0]][h, s, :count] if flagged else None
            returns = m["episode_return"][h, s, :count]
            times.append(
                learning_time_of(bad_episodes(returns, run.spec.solve_return, flags))
            )
        out["learning_time"] = times
    if flagged:
        out["final_treasure"] = [
            final_return(m[FLAGS[1]][h, s].astype(np.float32), m["episode_count"][h, s])
            for s in range(seeds)
        ]
    return out


def format_table(summary: Mapping[str, Any]) -> str:
    """One row per run and sweep point; ``~`` marks a rough interval (< 10 seeds)."""
    columns = (
        f"{'final_return mean+-std [95% CI]':>36s} {'IQM':>8s} {'eval':>8s} "
        f"{'episodes':>8s} {'steps':>9s} {'steps/s':>9s} {'compile':>8s} "
        f"{'blr_fail':>8s}"
    )
    width = max([28] + [len(point["label"]) for point in summary["points"]])
    header = f"{'point':{width}s} {columns}"
    rows = [header, "-" * len(header)]
    for point in summary["points"]:
        final = point["final_return"]
        if final["mean"] is None:
            final_text = "n/a"
            iqm = "n/a"
        else:
            low, high = final["ci95"]
            mark = "~" if final.get("rough") else ""
            final_text = (
                f"{final['mean']:.1f}+-{final['std']:.1f} {mark}[{low:.1f}, {high:.1f}]"
            )
            iqm = _num(final.get("iqm"))
        rows.append(
            f"{point['label']:{width}s} {final_text:>36s} {iqm:>8s} "
            f"{_num(point['eval_return']['mean']):>8s} "
            f"{_num(point['episodes']['mean'], 0):>8s} "
            f"{_num(point['steps']['mean'], 0):>9s} {point['steps_per_s']:9.0f} "
            f"{point['compile_s']:7.1f}s {point['blr_failures']:8d}"
        )
    for point in summary["points"]:
        if point.get("diverged"):
            steps = [v for v in point["per_seed"]["diverged_step"] if v is not None]
            rows.append(
                f"! {point['label']}: {point['diverged']} seed(s) diverged "
                f"(a non-finite TD loss, first at env step {min(steps)}); they ran on "
                "with a NaN network"
            )
    if any(point["final_return"].get("rough") for point in summary["points"]):
        rows.append(f"~ rough: an interval over fewer than {ROUGH_BELOW} seeds")
    return "\n".join(rows)


def _num(value: float | None, digits: int = 1) -> str:
    return "n/a" if value is None else f"{value:.{digits}f}"


MARKDOWN_HEADER = (
    "| env | run | final_return per seed | mean | eval_return per seed | mean "
    "| steps/s |\n|---|---|---|---|---|---|---|"
)


def markdown_rows(summary: Mapping[str, Any]) -> list[str]:
    """A finished folder's rows: every seed's final and eval return, and their
    means."""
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
