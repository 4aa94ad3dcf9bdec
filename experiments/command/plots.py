"""``curves.png``: training return against episodes and against env steps.

One line per run and sweep point: the mean over seeds of a trailing moving average, a
95% stratified-bootstrap band (rliable), and ``(rough)`` under 10 seeds.
"""

from __future__ import annotations

import io
from collections.abc import Sequence

import numpy as np

from experiments.command.plan import RunPlan
from experiments.command.report import ROUGH_BELOW, RunResult, band

SMOOTHING = 10  # episodes in the curves' moving average


def plot_curves(
    runs: Sequence[RunPlan], results: Sequence[RunResult], title: str = ""
) -> bytes:
    """The PNG's bytes."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    figure, (by_episode, by_step) = plt.subplots(1, 2, figsize=(12, 4.5))
    for run, result in zip(runs, results, strict=True):
        m = result.metrics
        for h, label in enumerate(run.point_labels()):
            counts = m["episode_count"][h]
            if len(counts) < ROUGH_BELOW:
                label += " (rough)"
            smooth = [
                moving_average(m["episode_return"][h, s, :c])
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
    ylabel = f"return ({SMOOTHING}-episode moving mean)"
    by_episode.set(xlabel="episode", ylabel=ylabel)
    by_step.set(xlabel="env steps", ylabel=ylabel)
    for axes in (by_episode, by_step):
        axes.grid(alpha=0.3)
        if axes.lines:
            axes.legend(fontsize="small")
    figure.suptitle(
        f"{title}: training return, mean and 95% stratified-bootstrap band over seeds"
    )
    figure.tight_layout()
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png", dpi=110)
    plt.close(figure)
    return buffer.getvalue()


def moving_average(x: np.ndarray, window: int = SMOOTHING) -> np.ndarray:
    """Trailing mean over up to ``window`` episodes (fewer at the start)."""
    total = np.cumsum(np.asarray(x, np.float64))
    shifted = np.concatenate([np.zeros(window), total])[: len(total)]
    return (total - shifted) / np.minimum(np.arange(1, len(x) + 1), window)


def _line(axes, x: np.ndarray, y: np.ndarray, label: str) -> None:
    low, high = band(y)
    (line,) = axes.plot(x, y.mean(axis=1), label=label, lw=1.5)
    axes.fill_between(x, low, high, color=line.get_color(), alpha=0.2, lw=0)
