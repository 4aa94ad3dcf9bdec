"""The reproduction report: every claim of the paper's Section 6, its numbers, its
figure and its verdict, generated from the run folders of ``experiments.paper``.

``python -m experiments.report results/paper`` writes ``results/paper/REPORT.md`` and
the figures under ``results/paper/figures/``; every number there is computed here from
the committed ``config.json``, ``summary.json`` and ``metrics.npz`` files. A series
whose folder is not finished yet is reported as missing and its claims as pending.

Measures, per seed (each over the training episodes, the paper's axis):

* ``final_return``: mean of the last 100 of the episodes (the paper's asymptotic return);
* ``jumpstart``: mean of the first 100 episodes;
* ``auc``: mean over all episodes (learning speed: the area under the curve);
* ``degradation``: the highest 100-episode moving mean minus ``final_return`` (>= 0);
* ``steps``: env steps the seed took for its episodes.

A comparison of two series is rliable's probability of improvement ``P(X > Y)`` over
seeds with a 95% stratified-bootstrap CI: ``better`` when the CI lies above 0.5,
``worse`` when below, else ``tie``. Each claim states its rule in the report.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments import folder, paper
from experiments.plots import moving_average
from experiments.report import diverged_steps, interval, seeded_numpy

WINDOW = 100  # episodes of final_return, jumpstart and the degradation's moving mean
FIRST_SEEDS = 5  # the paper's seed count: what 5 seeds alone would have said
REPS = 2000  # bootstrap resamples of every interval (the tests lower it)
MEASURES = ("final_return", "jumpstart", "auc", "degradation", "steps")
LOWER_IS_BETTER = {"degradation", "steps"}
RANDOM_EPISODES = 1000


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
    head: dict[str, np.ndarray]  # beta, mse_prior, mse_first, mse_last: [S, B]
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


EXTENSION = paper.EXTENSION


def _load_folder(out: Path, series: Series) -> Data | None:
    try:
        summary = folder.read_json(out / folder.SUMMARY)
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
    prefix = (
        f"run{point['run']}/" if f"run{point['run']}/episode_count" in arrays else ""
    )
    h = point["point"]
    counts = arrays[prefix + "episode_count"][h]
    take = int(counts.min())  # every seed's first episodes (all, at the episode budget)
    return Data(
        series=series,
        returns=arrays[prefix + "episode_return"][h, :, :take].astype(np.float64),
        lengths=arrays[prefix + "episode_length"][h, :, :take],
        end_steps=arrays[prefix + "episode_end_step"][h, :, :take],
        block_step=arrays[prefix + "block_step"],
        head={
            k: arrays[prefix + k][h]
            for k in ("beta", "mse_prior", "mse_first", "mse_last")
        },
        wall_s=folder.wall_seconds(summary),
        diverged_step=np.array(
            [
                -1 if v is None else v
                for v in diverged_steps(
                    arrays[prefix + "loss"][h], arrays[prefix + "block_step"]
                )
            ],
            np.int64,
        ),
    )


def load(root: Path, series: Series) -> Data | None:
    """The series' data, or ``None`` while its folder holds no finished run; the extra
    seeds of a finished ``<cell>-more`` folder (``experiments.paper ... extend=true``)
    come after the cell's own."""
    out = root / series.figure / series.cell
    data = _load_folder(out, series)
    more = _load_folder(out.with_name(out.name + EXTENSION), series)
    if data is not None and more is not None:
        episodes = min(data.returns.shape[1], more.returns.shape[1])
        blocks = min(len(data.block_step), len(more.block_step))
        data = Data(
            series=series,
            returns=np.concatenate(
                [data.returns[:, :episodes], more.returns[:, :episodes]]
            ),
            lengths=np.concatenate(
                [data.lengths[:, :episodes], more.lengths[:, :episodes]]
            ),
            end_steps=np.concatenate(
                [data.end_steps[:, :episodes], more.end_steps[:, :episodes]]
            ),
            block_step=data.block_step[:blocks],
            head={
                k: np.concatenate([v[:, :blocks], more.head[k][:, :blocks]])
                for k, v in data.head.items()
            },
            wall_s=data.wall_s + more.wall_s,
            diverged_step=np.concatenate([data.diverged_step, more.diverged_step]),
        )
    if data is not None and series.seeds is not None:
        data = dataclasses.replace(
            data,
            returns=data.returns[: series.seeds],
            lengths=data.lengths[: series.seeds],
            end_steps=data.end_steps[: series.seeds],
            head={k: v[: series.seeds] for k, v in data.head.items()},
            diverged_step=data.diverged_step[: series.seeds],
        )
    return data


def undecided(root: Path) -> set[tuple[str, str]]:
    """The cells to give more seeds, as ``(figure, cell)``: those of every series in a
    comparison of claims (a)-(d) whose CI straddles 0.5 (a *tie*) at its seed count,
    and every Figure 3 cell of an env where a comparison of claim (e) (best against
    worst dim, or tanh's spread against relu's) is a tie: "10 where a verdict is
    borderline". The Figure 3 series that is Figure 2's ipblr run is not flagged: it
    has its seeds already."""
    all_series, data = load_all(root)
    by_key = {key(s): s for items in all_series.values() for s in items}
    rows = claim_a(data, all_series["fig2"])[0] + claim_b(data, all_series["fig2"])[0]
    rows += claim_c(data, all_series["fig2"])[0] + claim_d(data, all_series["fig4a"])[0]
    out = set()
    for row in rows:
        if row["outcome"] == "tie":
            for name in (row["x"], row["y"]):
                s = by_key[name]
                out.add((s.figure, s.cell))
    dims, spreads, _, _ = claim_e(data, all_series["fig3"])
    borderline = {row["x"].split("/")[0] for row in dims if row["outcome"] == "tie"}
    borderline |= {row["env"] for row in spreads if row["outcome"] == "tie"}
    out |= {
        (s.figure, s.cell)
        for s in all_series["fig3"]
        if s.env in borderline and s.figure == "fig3"
    }
    return out


# --------------------------------------------------------------------------- series


def fig3_seeds(root: Path, env: str) -> int:
    """The seed count of ``env``'s Figure 3 cells: the protocol's, doubled once their
    ``<cell>-more`` extension (``experiments.paper fig3 extend=true``) has finished."""
    seeds = paper.PROTOCOL["fig3"]["seeds"]
    more = root / "fig3" / f"{env}-ipblr-D{paper.FIG3_DIMS[0]}-tanh{EXTENSION}"
    return 2 * seeds if (more / folder.SUMMARY).is_file() else seeds


def series_of(root: Path, envs: Sequence[str] = paper.ENVS) -> dict[str, list[Series]]:
    """Every figure's series, with the tuned values read from the tuning folders."""
    out: dict[str, list[Series]] = {
        k: [] for k in ("fig2", "ablation", "fig4a", "target", "fig3")
    }
    for env in envs:
        try:
            best = {agent: paper.tuned(root, env, agent) for agent in paper.TUNING_GRID}
        except ValueError:
            continue
        sigma, bdqn = best["ipblr"]["sigma"], best["bdqn"]
        ipblr = Series("ipblr", env, "fig2", f"{env}-ipblr")
        bdqn_paper = Series("bdqn paper", env, "fig2", f"{env}-bdqn", {"sigma": sigma})
        out["fig2"] += [
            ipblr,
            bdqn_paper,
            Series("bdqn tuned", env, "fig2", f"{env}-bdqn", {"sigma": bdqn["sigma"]}),
            Series("bdqn reference", env, "fig2", f"{env}-bdqn-reference"),
            Series("noisynet", env, "fig2", f"{env}-noisynet"),
            Series("dqn", env, "fig2", f"{env}-dqn"),
        ]
        fixed = Series(
            "informative, fixed beta", env, "ablation", f"{env}-informative-fixed"
        )
        out["ablation"] += [
            dataclasses.replace(ipblr, name="informative, adaptive beta"),
            fixed,
            Series("zero, adaptive beta", env, "ablation", f"{env}-zero-adaptive"),
            dataclasses.replace(bdqn_paper, name="zero, fixed beta"),
        ]
        if env == "CartPole":
            out["fig4a"] += [dataclasses.replace(ipblr, name="ipblr adaptive beta")]
            for beta in paper.FIG4A_BETAS:
                if beta == bdqn["beta"]:
                    s = dataclasses.replace(fixed, name=f"ipblr beta={beta:g}")
                else:
                    s = Series(
                        f"ipblr beta={beta:g}",
                        env,
                        "fig4a",
                        f"{env}-ipblr-fixed",
                        {"beta": beta},
                    )
                out["fig4a"].append(s)
            out["fig4a"].append(
                dataclasses.replace(bdqn_paper, name=f"bdqn beta={bdqn['beta']:g}")
            )
            for agent in ("dqn", "noisynet"):
                period = f"{env}-{agent}-period{paper.TARGET_PERIOD}"
                out["target"] += [
                    Series(
                        f"{agent}, copy at episode ends", env, "fig2", f"{env}-{agent}"
                    ),
                    Series(
                        f"{agent}, copy every {paper.TARGET_PERIOD} steps",
                        env,
                        "target",
                        period,
                    ),
                ]
        if env in paper.FIG3_ENVS:
            for dim in paper.FIG3_DIMS:
                for act in paper.FIG3_ACTIVATIONS:
                    name = f"D={dim} {act}"
                    if (dim, act) == (256, "tanh"):  # as many seeds as the others
                        seeds = fig3_seeds(root, env)
                        out["fig3"].append(
                            dataclasses.replace(ipblr, name=name, seeds=seeds)
                        )
                    else:
                        cell = f"{env}-ipblr-D{dim}-{act}"
                        out["fig3"].append(Series(name, env, "fig3", cell))
    return out


# --------------------------------------------------------------------------- statistics


def compare(x: np.ndarray, y: np.ndarray, lower_is_better: bool = False) -> dict:
    """P(X better than Y) over seeds with its 95% CI, and the outcome."""
    from rliable import library, metrics

    if lower_is_better:
        x, y = -x, -y
    with warnings.catch_warnings(), seeded_numpy():
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = library.get_interval_estimates(
            {"pair": (x[:, None], y[:, None])},
            metrics.probability_of_improvement,
            reps=REPS,
            random_state=np.random.RandomState(0),
        )
    low, high = np.ravel(ci["pair"]).astype(float)
    outcome = "better" if low > 0.5 else "worse" if high < 0.5 else "tie"
    poi = float(np.ravel(point["pair"])[0])
    return {"poi": poi, "ci": [float(low), float(high)], "outcome": outcome}


def normalised_aggregate(
    scores: Mapping[str, np.ndarray], normalisers: Mapping[str, tuple[float, float]]
) -> dict:
    """Mean and IQM over envs x seeds of min-max normalised scores, 95% CIs
    (stratified over envs); ``scores[env]`` is ``[S]``, seeds matched by count."""
    from rliable import library, metrics

    envs = [env for env in scores if env in normalisers]
    seeds = min(len(scores[env]) for env in envs)
    table = np.stack(
        [
            (scores[env][:seeds] - normalisers[env][0])
            / (normalisers[env][1] - normalisers[env][0])
            for env in envs
        ],
        axis=1,
    )  # [S, envs]

    def both(x):
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    with warnings.catch_warnings(), seeded_numpy():
        warnings.simplefilter("ignore", FutureWarning)
        point, ci = library.get_interval_estimates(
            {"x": table}, both, reps=REPS, random_state=np.random.RandomState(0)
        )
    return {
        "envs": envs,
        "mean": float(point["x"][0]),
        "mean_ci": [float(ci["x"][0][0]), float(ci["x"][1][0])],
        "iqm": float(point["x"][1]),
        "iqm_ci": [float(ci["x"][0][1]), float(ci["x"][1][1])],
    }


def random_policy_return(
    env_id: str, max_steps: int, episodes=RANDOM_EPISODES
) -> float:
    """Mean return of the uniform random policy (fixed key), on device."""
    import jax
    import jax.numpy as jnp

    from ipblr_jax.envs import make_env

    env, params = make_env(env_id, max_steps)
    actions = env.action_space(params).n

    def episode(key):
        key, reset = jax.random.split(key)
        _, state = env.reset(reset, params)

        def body(carry, _):
            key, state, total, running = carry
            key, k_act, k_step = jax.random.split(key, 3)
            action = jax.random.randint(k_act, (), 0, actions)
            _, state, reward, terminated, truncated, _ = env.step(
                k_step, state, action, params
            )
            total = total + jnp.where(running, reward, 0.0)
            return (key, state, total, running & ~(terminated | truncated)), None

        init = (key, state, jnp.zeros(()), jnp.ones((), bool))
        return jax.lax.scan(body, init, length=max_steps)[0][2]

    keys = jax.random.split(jax.random.key(20240), episodes)
    return float(jax.jit(jax.vmap(episode))(keys).mean())


def env_maximum(env_id: str, max_steps: int) -> float:
    """The largest return the env allows: CartPole +1 per step up to its limit;
    MountainCar and Acrobot cost 1 per step, so 0 bounds them."""
    return float(max_steps) if env_id.startswith("CartPole") else 0.0


# --------------------------------------------------------------------------- verdicts


@dataclasses.dataclass
class Verdict:
    claim: str
    verdict: str  # holds / partly / does not hold / pending
    rule: str
    five_seeds: str  # what the first 5 seeds alone give


def pair_verdict(outcomes: Sequence[str]) -> str:
    """holds: every comparison better; does not hold: none better; else partly."""
    if not outcomes:
        return "pending"
    better = sum(o == "better" for o in outcomes)
    if better == len(outcomes):
        return "holds"
    return "does not hold" if better == 0 else "partly"


def comparisons(
    data: Mapping[str, Data],
    pairs: Sequence[tuple[str, str]],
    measure: str,
    seeds: int | None = None,
) -> list[dict]:
    """One comparison per available pair ``(x, y)`` of series keys, on ``measure``."""
    rows = []
    for x, y in pairs:
        if x not in data or y not in data:
            continue
        a = data[x].measure(measure)[:seeds]
        b = data[y].measure(measure)[:seeds]
        result = compare(a, b, measure in LOWER_IS_BETTER)
        rows.append({"x": x, "y": y, "measure": measure, **result})
    return rows


def key(series: Series) -> str:
    return f"{series.env}/{series.name}"


# --------------------------------------------------------------------------- figures


def _band(values: np.ndarray):
    from experiments.report import band

    return band(values.T, max(REPS // 4, 50))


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
        for act in paper.FIG3_ACTIVATIONS:
            dims, means, lows, highs = [], [], [], []
            for dim in paper.FIG3_DIMS:
                k = f"{env}/D={dim} {act}"
                if k in data:
                    iv = interval(data[k].measure("final_return"), reps=REPS)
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


# --------------------------------------------------------------------------- the report


def _fmt_iv(values: np.ndarray) -> str:
    iv = interval(values, reps=REPS)
    if iv["mean"] is None:
        return "n/a"
    return (
        f"{iv['mean']:.1f} [{iv['ci95'][0]:.1f}, {iv['ci95'][1]:.1f}] | "
        f"{iv['iqm']:.1f} [{iv['iqm_ci95'][0]:.1f}, {iv['iqm_ci95'][1]:.1f}]"
    )


def measures_table(
    data: Mapping[str, Data], series: Sequence[Series], measures
) -> list[str]:
    """Mean [95% CI] | IQM [95% CI] of each measure, one row per series."""
    head = "| env | series | n | " + " | ".join(
        f"{m} mean [CI] | IQM [CI]" for m in measures
    )
    lines = [head, "|" + "---|" * (3 + 2 * len(measures))]
    for s in series:
        d = data.get(key(s))
        if d is None:
            lines.append(
                f"| {s.env} | {s.name} | missing: `{s.figure}/{s.cell}` not finished |"
            )
            continue
        cells = " | ".join(_fmt_iv(d.measure(m)) for m in measures)
        lines.append(f"| {s.env} | {s.name} | {d.seeds} | {cells} |")
    notes = [
        f"{s.env}/{s.name}: {int((d.diverged_step >= 0).sum())} of {d.seeds} seeds "
        f"(first at env step {int(d.diverged_step[d.diverged_step >= 0].min()):,})"
        for s in series
        if (d := data.get(key(s))) is not None and (d.diverged_step >= 0).any()
    ]
    if notes:
        lines += [
            "",
            "Diverged (a non-finite TD loss; such a seed runs on with a NaN network, "
            "whose greedy action is action 0, and its returns count as they come): "
            + "; ".join(notes)
            + ".",
        ]
    return lines


def comparison_table(rows: Sequence[Mapping]) -> list[str]:
    lines = [
        "| X | Y | measure | P(X better than Y) [95% CI] | outcome |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['x']} | {r['y']} | {r['measure']} | {r['poi']:.2f} "
            f"[{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | {r['outcome']} |"
        )
    return lines


def _combine(*verdicts: str) -> str:
    if "pending" in verdicts:
        return "pending"
    if all(v == "holds" for v in verdicts):
        return "holds"
    if all(v == "does not hold" for v in verdicts):
        return "does not hold"
    return "partly"


def _expected(series: Sequence[Series], names: Sequence[str]) -> int:
    return sum(s.name in names for s in series)


def claim_a(data, fig2, seeds=None):
    baselines = [
        n for n in ("bdqn paper", "bdqn tuned", "bdqn reference", "noisynet", "dqn")
    ]
    pairs = [(f"{e}/ipblr", f"{e}/{b}") for e in paper.ENVS for b in baselines]
    rows = comparisons(data, pairs, "final_return", seeds)
    verdict = pair_verdict([r["outcome"] for r in rows])
    if len(rows) < len(pairs):  # a missing pair could still turn it
        verdict = "pending"
    return rows, verdict


def claim_b(data, fig2, seeds=None):
    baselines = ("bdqn paper", "bdqn tuned", "bdqn reference", "noisynet", "dqn")
    pairs = [(f"{e}/ipblr", f"{e}/{b}") for e in paper.ENVS for b in baselines]
    jump = comparisons(data, pairs, "jumpstart", seeds)
    degr = comparisons(data, pairs, "degradation", seeds)
    verdicts = []
    for rows in (jump, degr):
        v = pair_verdict([r["outcome"] for r in rows])
        verdicts.append("pending" if len(rows) < len(pairs) else v)
    return jump + degr, _combine(*verdicts), verdicts


def claim_c(data, fig2, seeds=None):
    forms = ("bdqn paper", "bdqn tuned", "bdqn reference")
    pairs = [(f"{e}/{f}", f"{e}/noisynet") for f in forms for e in paper.ENVS]
    rows = comparisons(data, pairs, "final_return", seeds)
    tuned = [r["outcome"] for r in rows if r["x"].endswith("/bdqn tuned")]
    if len(tuned) < len(paper.ENVS):
        return rows, "pending"
    better, worse = tuned.count("better"), tuned.count("worse")
    verdict = (
        "holds"
        if better >= 2 and worse == 0
        else "does not hold"
        if better == 0
        else "partly"
    )
    return rows, verdict


def claim_d(data, fig4a, seeds=None):
    adaptive = "CartPole/ipblr adaptive beta"
    fixed = [key(s) for s in fig4a if "beta=" in s.name and s.name.startswith("ipblr")]
    stab = comparisons(data, [(adaptive, f) for f in fixed], "degradation", seeds)
    final = comparisons(data, [(adaptive, f) for f in fixed], "final_return", seeds)
    stable = pair_verdict([r["outcome"] for r in stab])
    if len(stab) < len(fixed):
        stable = "pending"
    pairs = [
        (f"{e}/informative, fixed beta", f"{e}/zero, fixed beta") for e in paper.ENVS
    ]
    speed = comparisons(data, pairs, "auc", seeds)
    cart = [r["outcome"] for r in speed if r["x"].startswith("CartPole/")]
    faster = (
        ("holds" if cart[0] == "better" else "does not hold") if cart else "pending"
    )
    return stab + final + speed, _combine(stable, faster), [stable, faster]


def claim_e(data, fig3, seeds=None):
    rows, spread_rows, matters = [], [], []
    for env in paper.FIG3_ENVS:
        spreads = {}
        for act in paper.FIG3_ACTIVATIONS:
            ks = [f"{env}/D={d} {act}" for d in paper.FIG3_DIMS]
            if not all(k in data for k in ks):
                matters.append("pending")
                continue
            values = [data[k].measure("final_return")[:seeds] for k in ks]
            means = [v.mean() for v in values]
            best, worst = ks[int(np.argmax(means))], ks[int(np.argmin(means))]
            r = comparisons(data, [(best, worst)], "final_return", seeds)
            rows += r
            matters.append(r[0]["outcome"])
            spreads[act] = values
        if len(spreads) == 2:
            diff, ci = _spread_difference(spreads["tanh"], spreads["relu"])
            outcome = "better" if ci[0] > 0 else "worse" if ci[1] < 0 else "tie"
            spread_rows.append({"env": env, "diff": diff, "ci": ci, "outcome": outcome})
    dims = "pending" if "pending" in matters or not matters else pair_verdict(matters)
    relu = pair_verdict([r["outcome"] for r in spread_rows])
    if len(spread_rows) < len(paper.FIG3_ENVS):
        relu = "pending"
    return rows, spread_rows, _combine(dims, relu), [dims, relu]


def _spread_difference(tanh: Sequence[np.ndarray], relu: Sequence[np.ndarray]):
    """Spread (max - min over dims of the mean final_return) of tanh minus relu's,
    with a 95% bootstrap CI (seeds resampled within each configuration)."""
    rng = np.random.default_rng(0)

    def spread(groups, resample):
        means = [
            (g[rng.integers(0, len(g), len(g))] if resample else g).mean()
            for g in groups
        ]
        return max(means) - min(means)

    point = spread(tanh, False) - spread(relu, False)
    boot = [spread(tanh, True) - spread(relu, True) for _ in range(REPS)]
    return float(point), [
        float(np.percentile(boot, 2.5)),
        float(np.percentile(boot, 97.5)),
    ]


def claim_f(data, fig2, seeds=None):
    beta_rows, mse_rows = [], []
    for env in paper.ENVS:
        d = data.get(f"{env}/ipblr")
        if d is None:
            continue
        beta = d.head["beta"][:seeds]
        ratio = beta.max(axis=1) / beta.min(axis=1)
        b = len(d.block_step)
        at = {
            f: float(np.median(beta[:, max(int(f * b) - 1, 0)]))
            for f in (0.1, 0.5, 1.0)
        }
        beta_rows.append({"env": env, "ratio": float(np.median(ratio)), "at": at})
        for name, start in (
            ("first -> last", "mse_first"),
            ("prior -> last", "mse_prior"),
        ):
            logs = np.log(d.head["mse_last"][:seeds] / d.head[start][:seeds]).mean(
                axis=1
            )
            iv = interval(logs, reps=REPS)
            outcome = (
                "better"
                if iv["ci95"][1] < 0
                else "worse"
                if iv["ci95"][0] > 0
                else "tie"
            )
            mse_rows.append({"env": env, "step": name, **iv, "outcome": outcome})
    if len(beta_rows) < len(paper.ENVS):
        return beta_rows, mse_rows, "pending", ["pending", "pending"]
    dynamic = (
        "holds"
        if all(r["ratio"] >= 2 for r in beta_rows)
        else ("does not hold" if all(r["ratio"] < 2 for r in beta_rows) else "partly")
    )
    reduces = pair_verdict(
        [r["outcome"] for r in mse_rows if r["step"] == "first -> last"]
    )
    return beta_rows, mse_rows, _combine(dynamic, reduces), [dynamic, reduces]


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


def _figure_files(root: Path, data, all_series) -> dict[str, str]:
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


def load_all(root: Path) -> tuple[dict[str, list[Series]], dict[str, Data]]:
    all_series = series_of(root)
    data = {}
    for items in all_series.values():
        for s in items:
            if key(s) not in data:
                d = load(root, s)
                if d is not None:
                    data[key(s)] = d
    return all_series, data


def _normalisers(root: Path, data) -> dict[str, tuple[float, float]]:
    out = {}
    for env in paper.ENVS:
        d = data.get(f"{env}/ipblr")
        if d is None:
            continue
        config = folder.read_json(root / "fig2" / f"{env}-ipblr" / folder.CONFIG)
        static = config["runs"][0]["static"]
        limit = static["max_steps_in_episode"]
        out[env] = (
            random_policy_return(static["env_id"], limit),
            env_maximum(static["env_id"], limit),
        )
    return out


def _wall_times(root: Path) -> list[str]:
    lines = [
        "| figure | cells finished | wall time (compile + run, this machine) | "
        "extra-seed cells finished (`extend=true`) | their wall time |",
        "|---|---|---|---|---|",
    ]

    def minutes(outs):
        return (
            sum(folder.wall_seconds(folder.read_json(o / folder.SUMMARY)) for o in outs)
            / 60
        )

    for figure in paper.FIGURES:
        cells = []
        for env in paper.ENVS:  # the envs whose tuning is there
            try:
                cells += paper.cells(figure, root, [env])
            except ValueError:
                continue
        outs = [c.out(root) for c in cells]
        done = [o for o in outs if (o / folder.SUMMARY).is_file()]
        more = [o.with_name(o.name + EXTENSION) for o in outs]
        more = [o for o in more if (o / folder.SUMMARY).is_file()]
        lines.append(
            f"| {figure} | {len(done)} / {len(cells)} | {minutes(done):.0f} min | "
            f"{len(more)} | {minutes(more):.0f} min |"
        )
    return lines


def _tuning_table(root: Path) -> list[str]:
    lines = [
        "| env | agent | configurations (final_return mean over 3 tuning seeds) | chosen |",
        "|---|---|---|---|",
    ]
    for env in paper.ENVS:
        for agent in paper.TUNING_GRID:
            out = root / "tuning" / f"{env}-{agent}"
            try:
                summary = folder.read_json(out / folder.SUMMARY)
                chosen = paper.tuned(root, env, agent)
            except (OSError, ValueError):
                lines.append(f"| {env} | {agent} | not run | |")
                continue
            points = "; ".join(
                f"{p['label'].removeprefix(agent).strip() or '-'}: {p['final_return']['mean']:.1f}"
                for p in summary["points"]
            )
            text = ", ".join(f"{k}={v:g}" for k, v in chosen.items())
            lines.append(f"| {env} | {agent} | {points} | {text} |")
    return lines


def build_report(root: Path) -> str:
    """The whole REPORT.md text (and the figures, drawn into ROOT/figures)."""
    all_series, data = load_all(root)
    figures = _figure_files(root, data, all_series)
    norm = _normalisers(root, data)
    fig2, fig3, fig4a = all_series["fig2"], all_series["fig3"], all_series["fig4a"]
    L: list[str] = []
    L += [
        "# Reproduction of Section 6: claims, numbers, verdicts",
        "",
        "Generated by `python -m experiments.report results/paper` from the committed run",
        "folders; no number below is typed by hand. Runs: `python -m experiments.paper",
        "FIGURE` for FIGURE in tuning, fig2, ablation, fig4a, target, fig3 (each figure's",
        "`COMMANDS` are printed by `python -m experiments.paper FIGURE dry_run=true`).",
        "",
        "## Protocol and fairness rules",
        "",
        "1. Tuning and reporting seeds never overlap: tuning uses base seed 0 (3 seeds, 300",
        "   episodes); every reported run uses base seed 10000.",
        "2. Equal tuning effort: 4 configurations per agent and env over its own free",
        "   hyperparameters, chosen by final_return; BDQN keeps the paper's beta = 100.",
        "3. BDQN in three forms: *paper* (ipblr's sigma, beta = 100), *tuned* (its own",
        f"   tuned sigma), *reference* (tuned, refit on {paper.REFERENCE_ROWS} x M = "
        f"{paper.REFERENCE_ROWS * 1000} rows from scratch with the zero prior).",
        "4. Ablation: prior {informative, zero} x beta {adaptive, fixed at BDQN's 100}.",
        f"5. Target sensitivity: dqn and noisynet also with a copy every {paper.TARGET_PERIOD} steps.",
        "6. Curves against episodes (the paper's axis) and env steps; `steps` below is the",
        "   env steps each seed took for its 1000 episodes.",
        "",
        "The paper's Section 6.3 protocol otherwise: 1000 episodes, limits CartPole 1000,",
        "MountainCar 1000, Acrobot 500; MLP 50-256, Adam 3e-4, gamma 0.99, buffer 1e5,",
        "batch 64, M = 1000.",
        "",
        "### Tuning (base seed 0)",
        "",
        *_tuning_table(root),
        "",
        "### Wall time on this 2-core CPU machine",
        "",
        *_wall_times(root),
        "",
        "### Measures and tests",
        "",
        f"Per seed: final_return = mean of the last {WINDOW} episodes; jumpstart = mean of the",
        f"first {WINDOW}; auc = mean of all episodes; degradation = best {WINDOW}-episode",
        "moving mean minus final_return. Over seeds: mean and IQM with 95% stratified-",
        "bootstrap CIs (rliable). A comparison is P(X better than Y) over seeds (rliable's",
        "probability of improvement) with a 95% bootstrap CI: *better* if the CI is above",
        "0.5, *worse* if below, else *tie*. Unless a claim says otherwise: **holds** when",
        "every comparison of the claim is *better*, **does not hold** when none is, else",
        "**partly**; **pending** while a run it needs is not finished.",
        "",
    ]
    if norm:
        L += [
            "Normalisers for cross-env aggregates: (return - random) / (max - random), with",
            f"random = the uniform random policy's mean return over {RANDOM_EPISODES} episodes",
            "and max = the largest return the env allows (CartPole: its limit; MountainCar,",
            "Acrobot: 0, every step costing 1).",
            "",
            "| env | random | max |",
            "|---|---|---|",
            *[f"| {e} | {r:.1f} | {m:.0f} |" for e, (r, m) in norm.items()],
            "",
        ]
    verdicts: list[tuple[str, str, str]] = []

    def record(claim: str, full: str, five: str):
        verdicts.append((claim, full, five))
        return [
            f"**Verdict: {full}** (the first {FIRST_SEEDS} seeds alone: {five}).",
            "",
        ]

    # (a)
    rows, verdict = claim_a(data, fig2)
    _, five = claim_a(data, fig2, FIRST_SEEDS)
    L += [
        "## (a) IP-BLR DQN has the best asymptotic return",
        "",
        f"![Figure 2]({figures['fig2']})",
        "",
        *measures_table(data, fig2, ("final_return", "steps")),
        "",
    ]
    agg_lines = []
    for name in dict.fromkeys(s.name for s in fig2):
        scores = {
            e: data[f"{e}/{name}"].measure("final_return")
            for e in norm
            if f"{e}/{name}" in data
        }
        if len(scores) == len(paper.ENVS):
            a = normalised_aggregate(scores, norm)
            agg_lines.append(
                f"| {name} | {a['mean']:.3f} [{a['mean_ci'][0]:.3f}, {a['mean_ci'][1]:.3f}] | "
                f"{a['iqm']:.3f} [{a['iqm_ci'][0]:.3f}, {a['iqm_ci'][1]:.3f}] |"
            )
    if agg_lines:
        L += [
            "Normalised final_return over the three envs (stratified over envs):",
            "",
            "| series | mean [95% CI] | IQM [95% CI] |",
            "|---|---|---|",
            *agg_lines,
            "",
        ]
    L += ["ipblr against each baseline, per env:", "", *comparison_table(rows), ""]
    L += record("(a) best asymptotic return", verdict, five)

    # (b)
    rows, verdict, parts = claim_b(data, fig2)
    _, five, _ = claim_b(data, fig2, FIRST_SEEDS)
    L += [
        "## (b) Quicker jumpstart and less degradation",
        "",
        *measures_table(data, fig2, ("jumpstart", "degradation")),
        "",
        *comparison_table(rows),
        "",
        f"Jumpstart: {parts[0]}; less degradation: {parts[1]} (holds only if both hold).",
        "",
    ]
    L += record("(b) quicker jumpstart, less degradation", verdict, five)

    # (c)
    rows, verdict = claim_c(data, fig2)
    _, five = claim_c(data, fig2, FIRST_SEEDS)
    L += [
        "## (c) BDQN is mostly better than NoisyNet",
        "",
        *comparison_table(rows),
        "",
        "Rule: BDQN in its tuned form against NoisyNet on final_return: holds if better on",
        "at least 2 of the 3 envs and worse on none; does not hold if better on none; the",
        "paper and reference forms are shown for context.",
        "",
    ]
    L += record("(c) BDQN mostly better than NoisyNet", verdict, five)

    # (d)
    rows, verdict, parts = claim_d(data, fig4a)
    _, five, _ = claim_d(data, fig4a, FIRST_SEEDS)
    ablation = all_series["ablation"]
    L += [
        "## (d) Adaptive beta is more stable than fixed beta; at beta = 100 IP-BLR converges faster than BDQN",
        "",
        f"![Figure 4a]({figures['fig4a']})",
        "",
        *measures_table(data, fig4a, ("final_return", "degradation", "auc")),
        "",
        "The 2 x 2 ablation (rule 4), all three envs:",
        "",
        f"![Ablation]({figures['ablation']})",
        "",
        *measures_table(data, ablation, ("final_return", "auc")),
        "",
        *comparison_table(rows),
        "",
        f"More stable (degradation of adaptive vs each fixed beta, CartPole): {parts[0]};",
        f"faster at beta = 100 (auc, informative vs zero prior with fixed beta, CartPole): {parts[1]}.",
        "",
    ]
    abl_rows = []
    for env in paper.ENVS:
        abl_rows += comparisons(
            data,
            [
                (f"{env}/informative, adaptive beta", f"{env}/zero, adaptive beta"),
                (f"{env}/informative, adaptive beta", f"{env}/informative, fixed beta"),
                (f"{env}/zero, adaptive beta", f"{env}/zero, fixed beta"),
            ],
            "final_return",
        )
    if abl_rows:
        L += [
            "Which component matters (final_return):",
            "",
            *comparison_table(abl_rows),
            "",
        ]
    L += record(
        "(d) adaptive beta stabler; informative prior faster at beta 100", verdict, five
    )

    # (e)
    rows, spreads, verdict, parts = claim_e(data, fig3)
    _, _, five, _ = claim_e(data, fig3, FIRST_SEEDS)
    fig3_counts = {env: fig3_seeds(root, env) for env in paper.FIG3_ENVS}
    base = paper.PROTOCOL["fig3"]["seeds"]
    L += [
        "## (e) The feature dim matters, ReLU less than Tanh",
        "",
        f"![Figure 3]({figures['fig3']})",
        "",
        *measures_table(data, fig3, ("final_return",)),
        "",
        "Best against worst feature dim, per env and activation:",
        "",
        *comparison_table(rows),
        "",
        "| env | spread(tanh) - spread(relu) of mean final_return [95% CI] | relu less sensitive |",
        "|---|---|---|",
        *[
            f"| {r['env']} | {r['diff']:.1f} [{r['ci'][0]:.1f}, {r['ci'][1]:.1f}] | {r['outcome']} |"
            for r in spreads
        ],
        "",
        f"Dim matters: {parts[0]}; ReLU less sensitive: {parts[1]}. Figure 3 runs "
        f"{base} seeds a cell, and {2 * base} in an env where a comparison "
        f"at {base} was a tie (`python -m experiments.paper fig3 extend=true`): "
        + ", ".join(f"{env} {n}" for env, n in fig3_counts.items())
        + ". The 256/tanh cell is Figure 2's ipblr run, its first seeds as many.",
        "",
    ]
    L += record("(e) feature dim matters, ReLU less sensitive", verdict, five)

    # (f)
    beta_rows, mse_rows, verdict, parts = claim_f(data, fig2)
    _, _, five, _ = claim_f(data, fig2, FIRST_SEEDS)
    L += [
        "## (f) beta follows a dynamic trend (4b); Algorithm 2 reduces the MSE (4c)",
        "",
        f"![Figure 4b, 4c]({figures['fig4bc']})",
        "",
        "| env | median beta at 10% / 50% / 100% of training | median over seeds of max/min beta |",
        "|---|---|---|",
        *[
            f"| {r['env']} | {r['at'][0.1]:.3g} / {r['at'][0.5]:.3g} / {r['at'][1.0]:.3g} | {r['ratio']:.3g} |"
            for r in beta_rows
        ],
        "",
        "| env | step | mean over seeds of mean log(MSE ratio) [95% CI] | reduced |",
        "|---|---|---|---|",
        *[
            f"| {r['env']} | {r['step']} | {r['mean']:.3f} [{r['ci95'][0]:.3f}, {r['ci95'][1]:.3f}] | {r['outcome']} |"
            for r in mse_rows
        ],
        "",
        f"Dynamic beta (max/min >= 2 on every env): {parts[0]}; Algorithm 2 reduces the",
        f"MSE (first -> last iteration, CI below 0 on every env): {parts[1]}.",
        "",
    ]
    L += record("(f) dynamic beta; Algorithm 2 reduces the MSE", verdict, five)

    target = all_series["target"]
    L += [
        "## Target-network sensitivity (rule 5)",
        "",
        f"![Target]({figures['target']})",
        "",
        *measures_table(data, target, ("final_return", "auc")),
        "",
        "## Where our reading of the paper could change a verdict",
        "",
        'See the README\'s "Deviations from the paper". The ones that bear on the claims:',
        "- eq (16) is read with the predictive covariance at the training inputs; another",
        "  reading moves the adaptive beta, so (d) and (f) depend on it;",
        "- the head is refit every 2000 env steps on M = 1000 uniform rows (Algorithm 1",
        "  leaves the interval open); a different schedule changes every BLR agent, (a)-(d);",
        "- the target network is copied at every episode end for every agent (Algorithm 1",
        "  line 18); rule 5 measures what that does to dqn and noisynet;",
        "- the tuned values come from 3 seeds and 300 episodes; a tuning at the full budget",
        "  could pick other values, which matters most where a comparison is a *tie*;",
        "- everything runs in float32: a seed whose TD loss overflowed (listed under a",
        "  table as diverged) might have run longer in float64. A diverged seed runs on",
        "  greedy on a NaN network (action 0), and its returns count in every measure.",
        "",
        "## Verdicts",
        "",
        "| claim | verdict | first 5 seeds alone |",
        "|---|---|---|",
        *[f"| {c} | {v} | {f} |" for c, v, f in verdicts],
        "",
    ]
    return "\n".join(L)


def write_report(root: Path) -> Path:
    text = build_report(root)
    path = root / "REPORT.md"
    path.write_text(text)
    return path
