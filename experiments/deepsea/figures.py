"""The DeepSea study's figures (matplotlib, off screen)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from experiments.deepsea.settings import (
    AGENTS,
    CONTROL,
    CONTROL_PAIRED,
    DEEP_AGENTS,
    EPISODES,
    PRIOR_SIZES,
    SIZES,
)
from ipblr_jax.harness.history import BAD_FRACTION


def plot(make, path: Path, *args) -> None:
    """Saves the figure ``make(*args)`` draws (off screen) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig = make(*args)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure(found, control=None):
    """Learning time against N (log y), per agent: median and 25-75% band over seeds,
    unsolved seeds at the budget, with the 2^N line of dithering exploration;
    ``control`` (:func:`experiments.deepsea.control.control`): its cells too, dashed
    (the mapping per seed)."""
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    lines = [(agent, agent, found, "-") for agent in AGENTS]
    for agent in (CONTROL, *DEEP_AGENTS, *CONTROL_PAIRED):
        lines.append((agent, f"{agent} (mapping per seed)", control or {}, "--"))
    for agent, label, cells, style in lines:
        sizes = sorted(s for a, s in cells if a == agent)
        if not sizes:
            continue
        scored = []  # per size, each seed's learning time (unsolved: the budget)
        for size in sizes:
            cell = cells[(agent, size)]
            scored.append([cell["budget"] if t is None else t for t in cell["times"]])
        median = [np.median(v) for v in scored]
        (line,) = ax.plot(sizes, median, style, marker="o", label=label)
        ax.fill_between(
            sizes,
            [np.percentile(v, 25) for v in scored],
            [np.percentile(v, 75) for v in scored],
            color=line.get_color(),
            alpha=0.2,
            lw=0,
        )
    grid = np.arange(min(SIZES), max(SIZES) + 1)
    ax.plot(grid, 2.0**grid, "k--", alpha=0.4, label="2^N")
    ax.axhline(EPISODES, color="gray", lw=0.8, label="budget (unsolved)")
    ax.set(
        yscale="log",
        ylim=(1, EPISODES * 3),
        xlabel="DeepSea size N",
        ylabel=f"episodes until < {BAD_FRACTION:.0%} bad episodes",
        title="DeepSea learning time (median, 25-75% over seeds)",
    )
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    fig.tight_layout()
    return fig


def _posterior_series(found, cells) -> list[tuple[str, dict, int, str]]:
    """The posterior figure's lines: ``(label, cell, size, line style)``."""
    series = []
    for agent, style in (("ipblr", "-"), ("bdqn", "--")):
        for size in SIZES:
            if (agent, size) in found:
                label = f"{agent} (N = {size})"
                series.append((label, found[(agent, size)], size, style))
    for prior, rule in (("zero", "adaptive"), ("informative", "fixed")):
        for size in PRIOR_SIZES:
            if (prior, rule, size) in cells:
                label = f"{prior} prior, {rule} beta (N = {size})"
                series.append((label, cells[(prior, rule, size)], size, ":"))
    return series


def posterior_figure(found, cells):
    """Median beta and posterior trace over seeds against env steps: the BLR agents
    of the sizes figure (colour: N) and the prior figure's cells (``PRIOR_SIZES``)."""
    from matplotlib import pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    colours = dict(
        zip(SIZES, plt.cm.viridis(np.linspace(0, 0.9, len(SIZES))), strict=True)
    )
    series = _posterior_series(found, cells)
    for label, cell, size, style in series:
        curves = cell["curves"]
        if "beta" not in curves:
            continue
        for ax, name in zip(axes, ("beta", "trace"), strict=True):
            ax.plot(
                curves["block_step"],
                curves[name],
                style,
                color=colours[size],
                label=label if ax is axes[0] else None,
            )
    caps = {c["beta_max"] for _, c, _, _ in series if c["beta_max"]}
    for cap in caps:
        axes[0].axhline(cap, color="red", lw=0.8, alpha=0.5)
    axes[0].set(yscale="log", xlabel="env step", ylabel="beta (median over seeds)")
    axes[1].set(
        yscale="log", xlabel="env step", ylabel="posterior trace (median over seeds)"
    )
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize="x-small", ncol=2)
    fig.suptitle(
        "DeepSea: the BLR posterior at each refit (-: ipblr, --: bdqn, "
        ":: the prior figure; red: beta_max)"
    )
    fig.tight_layout()
    return fig
