"""The reproduction's figures, drawn from the loaded series (matplotlib, off screen)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.command.plots import moving_average
from experiments.command.report import band, interval
from experiments.paper import measures, settings
from experiments.paper.series import Data, Series, key


def _band(values: np.ndarray):
    return band(values.T, max(measures.REPS // 4, 50))


def plot_curves(ax, items: Sequence[Data], smooth: int = 20, by: str = "episode"):
    """Mean over seeds of a trailing moving mean, with a 95% bootstrap band."""
    for data in items:
        smoothed = np.stack([moving_average(r, smooth) for r in data.returns])  # [S, E]
        if by == "episode":
            x = np.arange(1, smoothed.shape[1] + 1)
            y = smoothed
        else:
            last = int(data.end_steps[:, -1].min())
            x = np.linspace(int(data.end_steps[:, 0].max()), last, 200)
            y = np.stack(
                [
                    np.interp(x, e, s)
                    for e, s in zip(data.end_steps, smoothed, strict=True)
                ]
            )
        low, high = _band(y)
        (line,) = ax.plot(
            x, y.mean(axis=0), lw=1.3, label=f"{data.series.name} (n={data.seeds})"
        )
        ax.fill_between(x, low, high, color=line.get_color(), alpha=0.15, lw=0)
    ax.set(
        xlabel="episode" if by == "episode" else "env steps",
        ylabel=f"return ({smooth}-episode mean)",
    )
    ax.grid(alpha=0.3)


def figure_curves(
    data: Mapping[str, Data], series: Sequence[Series], title: str, both_axes=True
):
    """One row per env: return against episodes (and against env steps)."""
    from matplotlib import pyplot as plt

    envs = list(dict.fromkeys(s.env for s in series))
    cols = 2 if both_axes else 1
    fig, axes = plt.subplots(
        len(envs), cols, figsize=(6 * cols, 3.6 * len(envs)), squeeze=False
    )
    for row, env in enumerate(envs):
        items = [data[key(s)] for s in series if s.env == env and key(s) in data]
        for col, by in enumerate(("episode", "step")[:cols]):
            plot_curves(axes[row, col], items, by=by)
            axes[row, col].set_title(f"{env}, by {by}")
            if items:
                axes[row, col].legend(fontsize="x-small")
    fig.suptitle(title)
    fig.tight_layout()
    return fig


def figure_fig3(data: Mapping[str, Data], series: Sequence[Series]):
    """final_return against the feature dim, one line per activation, per env."""
    from matplotlib import pyplot as plt

    envs = list(dict.fromkeys(s.env for s in series))
    fig, axes = plt.subplots(
        1, max(len(envs), 1), figsize=(6 * max(len(envs), 1), 4), squeeze=False
    )
    for ax, env in zip(axes[0], envs, strict=False):
        for act in settings.FIG3_ACTIVATIONS:
            dims, means, lows, highs = [], [], [], []
            for dim in settings.FIG3_DIMS:
                k = f"{env}/D={dim} {act}"
                if k in data:
                    iv = interval(data[k].measure("final_return"), reps=measures.REPS)
                    dims.append(dim)
                    means.append(iv["mean"])
                    lows.append(iv["ci95"][0])
                    highs.append(iv["ci95"][1])
            if dims:
                err = [np.subtract(means, lows), np.subtract(highs, means)]
                ax.errorbar(dims, means, yerr=err, marker="o", capsize=3, label=act)
        ax.set(
            xscale="log", xlabel="feature dim (Omega)", ylabel="final_return", title=env
        )
        ax.grid(alpha=0.3)
        if ax.lines:
            ax.legend(fontsize="small")
    fig.suptitle("Figure 3: feature dim x activation, ipblr (mean, 95% CI)")
    fig.tight_layout()
    return fig


def figure_head(data: Mapping[str, Data], series: Sequence[Series]):
    """Figure 4b (beta over training) and 4c (MSE prior -> first -> last iteration)."""
    from matplotlib import pyplot as plt

    items = [data[key(s)] for s in series if s.name == "ipblr" and key(s) in data]
    fig, axes = plt.subplots(
        2, max(len(items), 1), figsize=(5 * max(len(items), 1), 7), squeeze=False
    )
    for col, d in enumerate(items):
        x = d.block_step[: d.head["beta"].shape[1]]
        beta = d.head["beta"]
        axes[0, col].plot(x, np.median(beta, axis=0), color="k", label="median")
        axes[0, col].fill_between(
            x,
            np.percentile(beta, 25, axis=0),
            np.percentile(beta, 75, axis=0),
            alpha=0.25,
            color="k",
            lw=0,
            label="25-75%",
        )
        axes[0, col].set(
            yscale="log",
            xlabel="env steps",
            ylabel="beta",
            title=f"{d.series.env}: beta (4b)",
        )
        for name in ("mse_prior", "mse_first", "mse_last"):
            axes[1, col].plot(
                x, np.median(d.head[name], axis=0), label=name.removeprefix("mse_")
            )
        axes[1, col].set(
            yscale="log",
            xlabel="env steps",
            ylabel="MSE (median over seeds)",
            title=f"{d.series.env}: MSE (4c)",
        )
        for ax in axes[:, col]:
            ax.grid(alpha=0.3)
            if ax.lines:
                ax.legend(fontsize="x-small")
    fig.tight_layout()
    return fig


FIGURE_TITLES = {
    "fig2": "Figure 2: training return (mean, 95% bootstrap band)",
    "ablation": "Ablation: prior x beta rule, ipblr's sigma",
    "fig4a": "Figure 4a: adaptive vs fixed beta, CartPole",
    "target": "Target copies: episode ends vs a fixed period",
    "fig3": "Figure 3: feature dim x activation",
    "fig4bc": "Figures 4b, 4c: beta and the MSE over training, ipblr",
}


def draw(name: str, data: Mapping[str, Data], all_series: Mapping[str, list[Series]]):
    """The matplotlib figure ``name`` (a key of :data:`FIGURE_TITLES`)."""
    if name == "fig3":
        return figure_fig3(data, all_series["fig3"])
    if name == "fig4bc":
        return figure_head(data, all_series["fig2"])
    return figure_curves(data, all_series[name], FIGURE_TITLES[name])


def figure_files(root: Path, data, all_series) -> dict[str, str]:
    """Draws every figure into ROOT/figures; ``{figure: relative path}``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    out = root / "figures"
    out.mkdir(parents=True, exist_ok=True)
    paths = {}
    for name in FIGURE_TITLES:
        fig = draw(name, data, all_series)
        fig.savefig(out / f"{name}.png", dpi=80)
        plt.close(fig)
        paths[name] = f"figures/{name}.png"
    return paths
