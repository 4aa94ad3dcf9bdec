"""The reproduction's series: which point of which run folder each curve is, and its
per-seed measures.

Measures, per seed (each over the training episodes, the paper's axis):

* ``final_return``: mean of the last 100 of the episodes (the paper's asymptotic
  return);
* ``jumpstart``: mean of the first 100 episodes;
* ``auc``: mean over all episodes (learning speed: the area under the curve);
* ``degradation``: the highest 100-episode moving mean minus ``final_return`` (>= 0);
* ``steps``: env steps the seed took for its episodes.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.command import folder, records
from experiments.command.report import diverged_steps
from experiments.figures.parts import seed_folders
from experiments.figures.suite import PAPER_AGENTS
from experiments.paper import extra, settings

WINDOW = 100  # episodes of final_return, jumpstart and the degradation's moving mean
MEASURES = ("final_return", "jumpstart", "auc", "degradation", "steps")
LOWER_IS_BETTER = {"degradation", "steps"}


@dataclasses.dataclass(frozen=True)
class Series:
    """One curve of a figure: a point of a finished run folder."""

    name: str
    env: str
    figure: str
    cell: str
    select: Mapping[str, float] = dataclasses.field(default_factory=dict)
    seeds: int | None = None  # use only the first ``seeds`` seeds (Figure 3's reuse)


@dataclasses.dataclass
class Data:
    """A series' arrays, ``S`` seeds; ``returns`` and ``lengths`` ``[S, E]``."""

    series: Series
    returns: np.ndarray
    lengths: np.ndarray
    end_steps: np.ndarray
    block_step: np.ndarray  # [B]
    head: dict[str, np.ndarray]  # beta, mse_prior, mse_first, mse_last: [S, B] (BLR)
    wall_s: float  # the whole folder's compile + run time (all its points)
    diverged_step: np.ndarray  # [S] first env step of a non-finite TD loss, -1: none

    @property
    def seeds(self) -> int:
        return self.returns.shape[0]

    def measure(self, name: str) -> np.ndarray:
        """``[S]`` values of one of :data:`MEASURES`."""
        r = self.returns
        if name == "final_return":
            return r[:, -WINDOW:].mean(axis=1)
        if name == "jumpstart":
            return r[:, :WINDOW].mean(axis=1)
        if name == "auc":
            return r.mean(axis=1)
        if name == "degradation":
            peak = np.array([_trailing(x, WINDOW).max() for x in r])
            return peak - r[:, -WINDOW:].mean(axis=1)
        if name == "steps":
            return self.end_steps[:, -1].astype(np.float64)
        raise KeyError(name)


def _trailing(x: np.ndarray, window: int) -> np.ndarray:
    """Full-window trailing means (or the whole mean if shorter than the window)."""
    if len(x) < window:
        return np.array([x.mean()])
    total = np.cumsum(np.concatenate([[0.0], x]))
    return (total[window:] - total[:-window]) / window


def _load_folder(out: Path, series: Series) -> Data | None:
    try:
        summary = records.read_json(out / folder.SUMMARY)
        arrays = dict(np.load(out / folder.METRICS))
    except (OSError, ValueError):
        return None
    matches = [
        p
        for p in summary["points"]
        if all(math.isclose(p["hparams"][k], v) for k, v in series.select.items())
    ]
    if len(matches) != 1:
        raise ValueError(
            f"{out}: {len(matches)} points match {dict(series.select)} (expected 1)"
        )
    point = matches[0]
    # A folder of several runs keeps each run's arrays under "run<i>/".
    prefix = f"run{point['run']}/"
    if prefix + "episode_count" not in arrays:
        prefix = ""

    def array(name: str) -> np.ndarray:
        return arrays[prefix + name]

    h = point["point"]
    take = int(array("episode_count")[h].min())  # every seed's first episodes
    block_step = array("block_step")
    diverged = diverged_steps(array("loss")[h], block_step)
    return Data(
        series=series,
        returns=array("episode_return")[h, :, :take].astype(np.float64),
        lengths=array("episode_length")[h, :, :take],
        end_steps=array("episode_end_step")[h, :, :take],
        block_step=block_step,
        # The refit metrics the agent records (none for one that never refits).
        head={
            k: array(k)[h]
            for k in ("beta", "mse_prior", "mse_first", "mse_last")
            if prefix + k in arrays
        },
        wall_s=folder.wall_seconds(summary),
        diverged_step=np.array([-1 if v is None else v for v in diverged], np.int64),
    )


def _joined(parts: Sequence[Data]) -> Data:
    """One series' data from runs of different seeds, in order: every seed's first
    episodes (as many as the shortest run's) and refits."""
    first = parts[0]
    episodes = min(d.returns.shape[1] for d in parts)
    blocks = min(len(d.block_step) for d in parts)
    return Data(
        series=first.series,
        returns=np.concatenate([d.returns[:, :episodes] for d in parts]),
        lengths=np.concatenate([d.lengths[:, :episodes] for d in parts]),
        end_steps=np.concatenate([d.end_steps[:, :episodes] for d in parts]),
        block_step=first.block_step[:blocks],
        head={
            k: np.concatenate([d.head[k][:, :blocks] for d in parts])
            for k in first.head
        },
        wall_s=sum(d.wall_s for d in parts),
        diverged_step=np.concatenate([d.diverged_step for d in parts]),
    )


def load(root: Path, series: Series) -> Data | None:
    """The series' data, or ``None`` while its cell has no finished folder: its own
    folder, or its parts that cover its seeds from the first on
    (:func:`experiments.figures.parts.seed_folders`), joined in seed order."""
    out = root / series.figure / series.cell
    found = [_load_folder(p, series) for p in seed_folders(out)]
    if not found or None in found:
        return None
    data = _joined(found)
    if series.seeds is None:
        return data
    seeds = series.seeds
    return dataclasses.replace(
        data,
        returns=data.returns[:seeds],
        lengths=data.lengths[:seeds],
        end_steps=data.end_steps[:seeds],
        head={k: v[:seeds] for k, v in data.head.items()},
        diverged_step=data.diverged_step[:seeds],
    )


def key(series: Series) -> str:
    """The series' key in the loaded data: ``env/name``."""
    return f"{series.env}/{series.name}"


def fig3_seeds(root: Path, env: str) -> int:
    """The seed count of ``env``'s Figure 3 cells, as the settings give them; once
    they have finished, as many as their folders hold."""
    cell = f"{env}-ipblr-D{settings.FIG3_DIMS[0]}-tanh"
    done = seed_folders(root / "fig3" / cell)
    if not done:
        return settings.cell_seeds("fig3", cell)
    return sum(records.read_json(p / folder.CONFIG)["runs"][0]["seeds"] for p in done)


def series_of(
    root: Path, envs: Sequence[str] = settings.ENVS
) -> dict[str, list[Series]]:
    """Every figure's series, with the tuned values read from the tuning folders."""
    out: dict[str, list[Series]] = {
        k: [] for k in ("fig2", "ablation", "fig4a", "target", "fig3", "extra")
    }
    for env in envs:
        try:
            best = {agent: settings.tuned(root, env, agent) for agent in PAPER_AGENTS}
        except ValueError:
            continue
        fig2 = fig2_series(env, best)
        out["fig2"] += fig2
        ablation = ablation_series(env, fig2)
        out["ablation"] += ablation
        if env == "CartPole":
            out["fig4a"] += fig4a_series(env, best, fig2, ablation[1])
            out["target"] += target_series(env)
        if env in settings.FIG3_ENVS:
            out["fig3"] += fig3_series(root, env, fig2[0])
        out["extra"] += extra_series(root, env)
    return out


def extra_series(root: Path, env: str) -> list[Series]:
    """Outside the claims: bootdqn and su (each once its tuning has finished) and
    ipblr with its DeepSea option (:data:`experiments.paper.extra.VARIANT`)."""
    out = []
    for agent in extra.AGENTS:
        try:
            settings.tuned(root, env, agent, extra.tuning_figure(agent))
        except ValueError:
            continue
        out.append(Series(agent, env, agent, f"{env}-{agent}"))
    variant = f"{env}-ipblr{extra.VARIANT}"
    out.append(Series(extra.VARIANT_NAME, env, "deep", variant))
    held = f"{env}-ipblr{extra.HELD_ONLY}"
    out.append(Series(extra.HELD_ONLY_NAME, env, "deep", held))
    return out


def fig2_series(env: str, best) -> list[Series]:
    """ipblr, BDQN in its three forms, noisynet and dqn."""
    ipblr_sigma = best["ipblr"]["sigma"]
    bdqn_sigma = best["bdqn"]["sigma"]
    return [
        Series("ipblr", env, "fig2", f"{env}-ipblr"),
        Series("bdqn paper", env, "fig2", f"{env}-bdqn", {"sigma": ipblr_sigma}),
        Series("bdqn tuned", env, "fig2", f"{env}-bdqn", {"sigma": bdqn_sigma}),
        Series("bdqn reference", env, "fig2", f"{env}-bdqn-reference"),
        Series("noisynet", env, "fig2", f"{env}-noisynet"),
        Series("dqn", env, "fig2", f"{env}-dqn"),
    ]


def ablation_series(env: str, fig2: Sequence[Series]) -> list[Series]:
    """The 2 x 2 of prior and beta rule; two corners are Figure 2's ipblr and bdqn."""
    ipblr, bdqn_paper = fig2[0], fig2[1]
    return [
        dataclasses.replace(ipblr, name="informative, adaptive beta"),
        Series("informative, fixed beta", env, "ablation", f"{env}-informative-fixed"),
        Series("zero, adaptive beta", env, "ablation", f"{env}-zero-adaptive"),
        dataclasses.replace(bdqn_paper, name="zero, fixed beta"),
    ]


def fig4a_series(env: str, best, fig2: Sequence[Series], fixed: Series) -> list[Series]:
    """ipblr adaptive and at each fixed beta (BDQN's is the ablation's ``fixed``
    cell), and the paper's bdqn."""
    ipblr, bdqn_paper = fig2[0], fig2[1]
    bdqn_beta = best["bdqn"]["beta"]
    out = [dataclasses.replace(ipblr, name="ipblr adaptive beta")]
    for beta in settings.FIG4A_BETAS:
        name = f"ipblr beta={beta:g}"
        if beta == bdqn_beta:
            out.append(dataclasses.replace(fixed, name=name))
        else:
            cell = f"{env}-ipblr-fixed"
            out.append(Series(name, env, "fig4a", cell, {"beta": beta}))
    out.append(dataclasses.replace(bdqn_paper, name=f"bdqn beta={bdqn_beta:g}"))
    return out


def target_series(env: str) -> list[Series]:
    """dqn and noisynet: a target copy at episode ends (Figure 2's) and periodic."""
    period = settings.TARGET_PERIOD
    out = []
    for agent in ("dqn", "noisynet"):
        at_ends = f"{agent}, copy at episode ends"
        periodic = f"{agent}, copy every {period} steps"
        out.append(Series(at_ends, env, "fig2", f"{env}-{agent}"))
        out.append(Series(periodic, env, "target", f"{env}-{agent}-period{period}"))
    return out


def fig3_series(root: Path, env: str, ipblr: Series) -> list[Series]:
    """Every feature dim and activation; 256/tanh is Figure 2's ipblr run."""
    out = []
    for dim in settings.FIG3_DIMS:
        for act in settings.FIG3_ACTIVATIONS:
            name = f"D={dim} {act}"
            if (dim, act) == (256, "tanh"):  # as many seeds as the others
                seeds = fig3_seeds(root, env)
                out.append(dataclasses.replace(ipblr, name=name, seeds=seeds))
            else:
                cell = f"{env}-ipblr-D{dim}-{act}"
                out.append(Series(name, env, "fig3", cell))
    return out


def load_all(root: Path) -> tuple[dict[str, list[Series]], dict[str, Data]]:
    """Every figure's series, and the data of those whose folder is finished."""
    all_series = series_of(root)
    data = {}
    for items in all_series.values():
        for s in items:
            if key(s) not in data:
                d = load(root, s)
                if d is not None:
                    data[key(s)] = d
    return all_series, data
