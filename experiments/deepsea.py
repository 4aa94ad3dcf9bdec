"""Deep exploration on DeepSea (bsuite's ``deep_sea`` protocol), for every agent.

    python -m experiments.deepsea tuning     # N = 10, 4 configs per agent, base seed 0, 3 seeds
    python -m experiments.deepsea sizes      # N in {10, 14, 20, 30, 40, 50} x 4 agents, 10 seeds (5 at N >= 30)
    python -m experiments.deepsea sizes extend=true  # the next 5 seeds at N >= 30
    python -m experiments.deepsea prior      # N in {10, 14, 20}: each beta rule with the other prior
    python -m experiments.deepsea draw       # N in {10, 14, 20}: the draw held for an episode
    python -m experiments.deepsea report     # REPORT.md, deepsea.png, deepsea_posterior.png

The figures are run like ``experiments.paper``'s (one ``experiments.run`` command per
cell, finished cells skipped, interrupted ones resumed; ``cells=[N10-*]`` narrows).

The protocol: 10,000 episodes per size; a seed's learning time is the first episode at
which the fraction of its episodes so far that missed the treasure (return < 0.5)
falls below 0.9, and it solves the size if that happens within the budget. A run stops
early once every seed has solved (``solve_return=0.5``). Every size keeps the same BLR
schedule in env steps (a refit every 2000 steps) and bsuite's baseline replay
capacity of 10,000 (a 1e5 buffer of 2500-wide observations would be 2 GB per seed).
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments import folder, paper
from experiments.paper import EXTENSION, Cell, Suite, _cell
from ipblr_jax.history import BAD_FRACTION, learning_time

ROOT = Path("results") / "deepsea"
FIGURES = ("tuning", "sizes", "prior", "draw")
AGENTS = tuple(paper.TUNING_GRID)
SIZES = (10, 14, 20, 30, 40, 50)
TUNING_SIZE = 10
EPISODES = 10_000
SOLVE_RETURN = 0.5  # the treasure is 1 (less a 0.01 cost per right move), else <= 0
BUFFER_SIZE = 10_000
PROTOCOL = {
    "tuning": {"seeds": 3, "seed": 0},
    "sizes": {"seeds": 10, "seed": 10000},
    "prior": {"seeds": 10, "seed": 10000},
    "draw": {"seeds": 10, "seed": 10000},
}
# The CPU budget: an agent that never solves costs 10,000 x N steps a seed, about
# 70 min for 10 seeds at N = 50 here. From this size on a cell runs 5 seeds first;
# `sizes extend=true` adds the next 5 (folder <cell>-more), as the budget allows.
LARGE_SIZE = 30
LARGE_SEEDS = 5
# The prior figure separates ipblr's two differences from bdqn, the informative prior
# and the adaptive beta: with the sizes cells (ipblr = informative + adaptive, bdqn =
# zero + fixed) its two cells make the 2 x 2 at each of these sizes. Each takes the
# tuned values of the agent it shares the beta rule with, so within a beta rule only
# the prior differs.
PRIOR_SIZES = (10, 14, 20)
PRIOR_CELLS = {  # cell suffix -> (agent, the run keys that swap its prior)
    "informative-fixed": ("bdqn", {"prior": "informative"}),
    "zero-adaptive": ("ipblr", {"prior": "zero"}),
}
FACTORIAL = {  # (prior, beta rule) -> (figure, cell suffix)
    ("informative", "adaptive"): ("sizes", "ipblr"),
    ("zero", "adaptive"): ("prior", "zero-adaptive"),
    ("informative", "fixed"): ("prior", "informative-fixed"),
    ("zero", "fixed"): ("sizes", "bdqn"),
}
# The draw figure: Algorithm 1 draws new exploration noise at every env step (a
# Thompson draw, or NoisyNet's noise). Its cells hold one draw for a whole episode
# (draw=episode, as RLSVI and Bootstrapped DQN hold theirs), each with its agent's
# tuned values from the per-step draw, not retuned; dqn has no draw to hold. Each
# pairs with the sizes cell of its agent and size.
DRAW_SIZES = (10, 14, 20)
DRAW_AGENTS = ("ipblr", "bdqn", "noisynet")


def _common(figure: str) -> dict:
    return {
        **PROTOCOL[figure],
        "episodes": EPISODES,
        "solve_return": SOLVE_RETURN,
        "buffer_size": BUFFER_SIZE,
        "nonfinite": "record",  # a diverged seed counts as unsolved; the rest run on
    }


def seed_learning_times(out: Path) -> list[dict]:
    """Per point of a finished folder: its label, hparams, run index and the learning
    time of every seed (``None``: not solved within its episodes)."""
    summary = folder.read_json(out / folder.SUMMARY)
    arrays = np.load(out / folder.METRICS)
    points = []
    for point in summary["points"]:
        prefix = (
            f"run{point['run']}/"
            if f"run{point['run']}/episode_count" in arrays
            else ""
        )
        returns = arrays[prefix + "episode_return"][point["point"]]
        counts = arrays[prefix + "episode_count"][point["point"]]
        times = [
            learning_time(r[:c], SOLVE_RETURN)
            for r, c in zip(returns, counts, strict=True)
        ]
        points.append(
            {**point, "learning_times": times, "episodes": [int(c) for c in counts]}
        )
    return points


def _score(times: Sequence[int | None], budget: int) -> float:
    """Mean learning time, an unsolved seed counting as the budget + 1."""
    return float(np.mean([budget + 1 if t is None else t for t in times]))


def tuned(root: Path, agent: str, episodes: int = EPISODES) -> dict[str, float]:
    """The tuning point of ``agent`` with the lowest mean learning time."""
    out = root / "tuning" / f"N{TUNING_SIZE}-{agent}"
    try:
        points = seed_learning_times(out)
        config = folder.read_json(out / folder.CONFIG)
    except (OSError, ValueError):
        raise ValueError(
            f"no finished tuning run in {out}: run `python -m experiments.deepsea "
            f"tuning root={root}` first"
        ) from None
    best = min(points, key=lambda p: _score(p["learning_times"], episodes))
    return paper.point_values(best, config, agent)


def cells(figure: str, root: Path, envs=None, blr_size: int = 1000) -> list[Cell]:
    """The cells of ``figure``: ``N<size>-<agent>``, by size then agent."""
    del blr_size
    if envs is not None:
        raise ValueError("envs does not apply to DeepSea; use cells=[N10-*] to narrow")
    common = _common(figure)
    if figure == "tuning":
        return [
            _cell(
                figure,
                f"N{TUNING_SIZE}-{agent}",
                "DeepSea",
                agent,
                common,
                size=TUNING_SIZE,
                **grid,
            )
            for agent, grid in paper.TUNING_GRID.items()
        ]
    best = {agent: tuned(root, agent) for agent in AGENTS}
    if figure == "draw":
        return [
            _cell(
                figure,
                f"N{size}-{agent}-episode",
                "DeepSea",
                agent,
                common,
                size=size,
                **best[agent],
                draw="episode",
            )
            for size in DRAW_SIZES
            for agent in DRAW_AGENTS
        ]
    if figure == "prior":
        return [
            _cell(
                figure,
                f"N{size}-{suffix}",
                "DeepSea",
                agent,
                common,
                size=size,
                **best[agent],
                **swap,
            )
            for size in PRIOR_SIZES
            for suffix, (agent, swap) in PRIOR_CELLS.items()
        ]
    return [
        _cell(
            figure,
            f"N{size}-{agent}",
            "DeepSea",
            agent,
            {**common, **({"seeds": LARGE_SEEDS} if size >= LARGE_SIZE else {})},
            size=size,
            **best[agent],
        )
        for size in SIZES
        for agent in AGENTS
    ]


def short_of_seeds(root: Path) -> set[tuple[str, str]]:
    """The sizes cells run at fewer seeds than the protocol's 10 (N >= 30): those
    whose ``<cell>-more`` folder ``sizes extend=true`` runs (a finished one is
    skipped)."""
    del root
    return {
        ("sizes", f"N{size}-{agent}")
        for size in SIZES
        for agent in AGENTS
        if size >= LARGE_SIZE
    }


DEEPSEA = Suite(
    "experiments.deepsea",
    FIGURES,
    cells,
    ROOT,
    short_of_seeds,
    f"run at fewer than {PROTOCOL['sizes']['seeds']} seeds",
)


# --------------------------------------------------------------------------- analysis


def read_cell(path: Path) -> dict | None:
    """A finished cell with its ``<cell>-more`` seeds, if any: ``{times, episodes,
    budget, wall_s, diagnostics, curves, beta_max}``, or None when not finished.

    ``diagnostics``: the median over seeds of each seed's beta, posterior trace and
    KL(posterior, prior) at its last refit. ``curves``: ``block_step`` and the median
    over seeds of beta and trace at each refit, over the refits every part ran."""
    if not (path / folder.SUMMARY).is_file():
        return None
    more = path.with_name(path.name + EXTENSION)
    parts = [path] + [more] * (more / folder.SUMMARY).is_file()
    points = [seed_learning_times(p)[0] for p in parts]
    config = folder.read_json(path / folder.CONFIG)["runs"][0]
    arrays = [np.load(p / folder.METRICS) for p in parts]
    finals, curves = {}, {}
    blocks = min(len(a["block_step"]) for a in arrays)
    for name in ("beta", "trace", "kl_posterior_prior"):
        values = [a[name][0] for a in arrays]  # [S, B] per part
        if not all(v.size for v in values):
            continue
        last = np.concatenate([v[:, -1] for v in values])
        if np.isfinite(last).any():
            finals[name] = float(np.nanmedian(last))
        with warnings.catch_warnings():  # a refit at which every seed is non-finite
            warnings.simplefilter("ignore", RuntimeWarning)
            stacked = np.concatenate([v[:, :blocks] for v in values])
            curves[name] = np.nanmedian(stacked, 0)
    if curves:
        curves["block_step"] = arrays[0]["block_step"][:blocks]
    summaries = [folder.read_json(p / folder.SUMMARY) for p in parts]
    return {
        "wall_s": sum(folder.wall_seconds(summary) for summary in summaries),
        "machines": [machine_text(summary.get("machine")) for summary in summaries],
        "times": [t for p in points for t in p["learning_times"]],
        "episodes": [e for p in points for e in p["episodes"]],
        "budget": config["episodes"],
        "diagnostics": finals,
        "curves": curves,
        "beta_max": config["static"].get("beta_max"),
    }


def results(root: Path) -> dict[tuple[str, int], dict]:
    """``{(agent, size): read_cell(...)}`` of the finished sizes cells."""
    out = {}
    for size in SIZES:
        for agent in AGENTS:
            found = read_cell(root / "sizes" / f"N{size}-{agent}")
            if found is not None:
                out[(agent, size)] = found
    return out


def factorial(root: Path) -> dict[tuple[str, str, int], dict]:
    """``{(prior, beta rule, size): read_cell(...)}``: the prior figure's cells with
    the sizes cells they pair with, at ``PRIOR_SIZES``."""
    out = {}
    for size in PRIOR_SIZES:
        for (prior, rule), (figure, suffix) in FACTORIAL.items():
            found = read_cell(root / figure / f"N{size}-{suffix}")
            if found is not None:
                out[(prior, rule, size)] = found
    return out


def draws(root: Path) -> dict[tuple[str, str, int], dict]:
    """``{(agent, draw, size): read_cell(...)}``: the draw figure's cells (``episode``)
    with the sizes cells they pair with (``step``), at ``DRAW_SIZES``."""
    out = {}
    for size in DRAW_SIZES:
        for agent in DRAW_AGENTS:
            for draw, path in _draw_paths(root, agent, size).items():
                found = read_cell(path)
                if found is not None:
                    out[(agent, draw, size)] = found
    return out


def _draw_paths(root: Path, agent: str, size: int) -> dict[str, Path]:
    return {
        "step": root / "sizes" / f"N{size}-{agent}",
        "episode": root / "draw" / f"N{size}-{agent}-episode",
    }


def cap_step(cell: Mapping) -> int | None:
    """The first refit's env step at which the median beta over seeds is at the
    run's ``beta_max`` (to float32 rounding), or None if it never gets there."""
    beta, cap = cell["curves"].get("beta"), cell["beta_max"]
    if beta is None or cap is None:
        return None
    hit = np.flatnonzero(beta >= np.float32(cap) * (1 - 1e-6))
    return int(cell["curves"]["block_step"][hit[0]]) if hit.size else None


def _solved_and_median(cell: Mapping) -> tuple[str, str]:
    """``"solved/seeds"`` and the median learning time (unsolved at the budget + 1:
    ``> budget`` when the median is unsolved)."""
    solved = sum(t is not None for t in cell["times"])
    median = np.median(_scored(cell))
    text = f"{median:.0f}" if median <= cell["budget"] else f"> {cell['budget']}"
    return f"{solved}/{len(cell['times'])}", text


def table(found: Mapping[tuple[str, int], dict]) -> list[str]:
    lines = [
        "| agent | N | seeds | solved | median learning time (episodes) | 2^N | "
        "median final beta | median final trace | median final KL(post, prior) | "
        "wall time |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for (agent, size), r in sorted(
        found.items(), key=lambda kv: (AGENTS.index(kv[0][0]), kv[0][1])
    ):
        solved, text = _solved_and_median(r)
        d = r["diagnostics"]
        cols = [
            f"{d[k]:.3g}" if k in d else "-"
            for k in ("beta", "trace", "kl_posterior_prior")
        ]
        lines.append(
            f"| {agent} | {size} | {len(r['times'])} | {solved} | {text} | {2**size:.3g} | "
            + " | ".join(cols)
            + f" | {r['wall_s'] / 60:.0f} min |"
        )
    return lines + machine_note(found)


def machine_text(machine: Mapping | None) -> str | None:
    """A summary's machine record in words: ``"<cpu> (<n> CPUs)"`` on the CPU,
    ``"<devices> x <device kind> (<backend>)"`` on an accelerator; None for a folder
    written before run folders recorded it."""
    if not machine:
        return None
    cpu = f"{machine['cpu']} ({machine['cpu_count']} CPUs)"
    if machine["backend"] == "cpu":
        return cpu
    return f"{machine['devices']} x {machine['device_kind']} ({machine['backend']})"


def machine_note(found: Mapping[tuple[str, int], dict]) -> list[str]:
    """Which machine each cell's wall time was measured on, where recorded."""
    cells: dict[str | None, list[str]] = {}
    for (agent, size), r in sorted(found.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        for text in dict.fromkeys(r.get("machines", [None])):
            cells.setdefault(text, []).append(f"N{size}-{agent}")
    if list(cells) == [None]:
        return []
    ran = [f"{', '.join(names)} on {text}" for text, names in cells.items() if text]
    line = "Wall times depend on the machine: " + "; ".join(ran)
    if None in cells:
        line += "; the other cells' folders predate the machine record"
    return ["", line + "."]


def reach(found: Mapping[tuple[str, int], dict], agent: str) -> int | None:
    """The largest size at which at least half of the agent's seeds solved."""
    sizes = [
        size
        for (a, size), r in found.items()
        if a == agent and sum(t is not None for t in r["times"]) * 2 >= len(r["times"])
    ]
    return max(sizes) if sizes else None


def reach_text(found: Mapping[tuple[str, int], dict], agent: str) -> str:
    """``reach`` in words, for the verdict lines."""
    got = reach(found, agent)
    if got is None:
        return "no size is solved by at least half its seeds"
    return f"the largest size solved by at least half its seeds is N = {got}"


def _scored(cell: Mapping) -> np.ndarray:
    """``[S]`` learning times, an unsolved seed at the budget + 1."""
    return np.array(
        [cell["budget"] + 1 if t is None else t for t in cell["times"]], float
    )


NEITHER = "neither solves"  # the outcome when no seed of either cell solved


def sooner(x: Mapping, y: Mapping) -> dict:
    """P(cell ``x``'s seeds learn sooner than ``y``'s) [95% CI] and the outcome:
    better, worse, tie, or ``NEITHER`` when no seed of either solved (no evidence
    either way, as the P of 0.5 [0.5, 0.5] there would hide)."""
    from experiments.reproduction import compare

    out = compare(_scored(x), _scored(y), lower_is_better=True)
    if all(t is None for t in [*x["times"], *y["times"]]):
        out["outcome"] = NEITHER
    return out


def agent_comparison(found) -> list[dict]:
    """ipblr against bdqn per size (the prior and the beta rule together): P(ipblr
    learns sooner), unsolved = budget + 1."""
    return [
        {"size": size, **sooner(found[("ipblr", size)], found[("bdqn", size)])}
        for size in SIZES
        if ("ipblr", size) in found and ("bdqn", size) in found
    ]


def prior_effect(cells) -> list[dict]:
    """Per beta rule and size of :func:`factorial`: P(the informative prior learns
    sooner than the zero prior), the beta rule held."""
    return [
        {"rule": rule, "size": size, **sooner(cells[i], cells[z])}
        for rule in ("fixed", "adaptive")
        for size in PRIOR_SIZES
        if (i := ("informative", rule, size)) in cells
        and (z := ("zero", rule, size)) in cells
    ]


def draw_effect(cells) -> list[dict]:
    """Per agent and size of :func:`draws`: P(the draw held for an episode learns
    sooner than a draw every step)."""
    return [
        {"agent": agent, "size": size, **sooner(cells[e], cells[s])}
        for agent in DRAW_AGENTS
        for size in DRAW_SIZES
        if (e := (agent, "episode", size)) in cells
        and (s := (agent, "step", size)) in cells
    ]


def plot(make, path: Path, *args) -> None:
    """Saves the figure ``make(*args)`` draws (off screen) to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig = make(*args)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def figure(found):
    """Learning time against N (log y), per agent: median and 25-75% band over seeds,
    unsolved seeds at the budget, with the 2^N line of dithering exploration."""
    from matplotlib import pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for agent in AGENTS:
        sizes = sorted(s for a, s in found if a == agent)
        if not sizes:
            continue
        scored = [
            [
                found[(agent, s)]["budget"] if t is None else t
                for t in found[(agent, s)]["times"]
            ]
            for s in sizes
        ]
        median = [np.median(v) for v in scored]
        (line,) = ax.plot(sizes, median, marker="o", label=agent)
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


def posterior_figure(found, cells):
    """Median beta and posterior trace over seeds against env steps: the BLR agents
    of the sizes figure (colour: N) and the prior figure's cells (``PRIOR_SIZES``)."""
    from matplotlib import pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2), sharex=True)
    colours = dict(
        zip(SIZES, plt.cm.viridis(np.linspace(0, 0.9, len(SIZES))), strict=True)
    )
    series = [
        (f"{agent} (N = {size})", found[(agent, size)], size, style)
        for agent, style in (("ipblr", "-"), ("bdqn", "--"))
        for size in SIZES
        if (agent, size) in found
    ] + [
        (
            f"{prior} prior, {rule} beta (N = {size})",
            cells[(prior, rule, size)],
            size,
            ":",
        )
        for prior, rule in (("zero", "adaptive"), ("informative", "fixed"))
        for size in PRIOR_SIZES
        if (prior, rule, size) in cells
    ]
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


VERDICT = "## Verdict"  # the README copies the report from this heading on


def tuning_table(root: Path) -> list[str]:
    """Per agent, every tuning configuration's mean learning time (unsolved seeds
    at the budget + 1) and the one the sizes figure uses."""
    lines = [
        "| agent | configurations (mean learning time over 3 tuning seeds) | chosen |",
        "|---|---|---|",
    ]
    for agent in AGENTS:
        out = root / "tuning" / f"N{TUNING_SIZE}-{agent}"
        try:
            points = seed_learning_times(out)
            config = folder.read_json(out / folder.CONFIG)
        except (OSError, ValueError):
            lines.append(f"| {agent} | not run yet | - |")
            continue
        budget = EPISODES  # as :func:`tuned` scores them

        def name(point, config=config, agent=agent):
            values = paper.point_values(point, config, agent)
            return ", ".join(f"{k}={v:g}" for k, v in values.items())

        cells = [
            f"{name(p)}: {_score(p['learning_times'], budget):.0f}" for p in points
        ]
        best = min(points, key=lambda p: _score(p["learning_times"], budget))
        lines.append(f"| {agent} | {'; '.join(cells)} | {name(best)} |")
    return lines


def _tally(rows: Sequence[Mapping], better: str, worse: str) -> str:
    """``better``, ``worse`` or no measurable difference, by the count of better
    against worse comparisons, with the counts."""
    outcomes = [r["outcome"] for r in rows]
    n_better, n_worse = outcomes.count("better"), outcomes.count("worse")
    word = (
        better
        if n_better > n_worse
        else worse
        if n_worse > n_better
        else "no measurable difference"
    )
    neither = outcomes.count(NEITHER)
    return (
        f"{word} ({n_better} better, {n_worse} worse, {outcomes.count('tie')} tied, "
        f"of {len(outcomes) - neither} comparisons where a seed solved; in "
        f"{neither} more neither solves)"
    )


CELL_COLUMNS = (
    "seeds | solved | median learning time | median final beta | median final trace |"
)


def _cell_columns(cell: Mapping | None) -> str:
    """A cell's :data:`CELL_COLUMNS` (``-``: no BLR head), or ``not run yet``."""
    if cell is None:
        return "not run yet |||||"
    solved, text = _solved_and_median(cell)
    d = cell["diagnostics"]
    finals = " | ".join(f"{d[k]:.3g}" if k in d else "-" for k in ("beta", "trace"))
    return f"{len(cell['times'])} | {solved} | {text} | {finals} |"


def factorial_table(cells: Mapping[tuple[str, str, int], dict]) -> list[str]:
    lines = [
        f"| N | prior | beta rule | cell | {CELL_COLUMNS}",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for size in PRIOR_SIZES:
        for (prior, rule), (figure, suffix) in FACTORIAL.items():
            lines.append(
                f"| {size} | {prior} | {rule} | {figure}/N{size}-{suffix} | "
                + _cell_columns(cells.get((prior, rule, size)))
            )
    return lines


def draw_table(cells: Mapping[tuple[str, str, int], dict], root: Path) -> list[str]:
    lines = [
        f"| agent | N | draw | cell | {CELL_COLUMNS}",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for agent in DRAW_AGENTS:
        for size in DRAW_SIZES:
            for draw, path in _draw_paths(root, agent, size).items():
                lines.append(
                    f"| {agent} | {size} | {draw} | {path.relative_to(root)} | "
                    + _cell_columns(cells.get((agent, draw, size)))
                )
    return lines


def write_report(root: Path) -> Path:
    found = results(root)
    cells = factorial(root)
    held = draws(root)
    plot(figure, root / "deepsea.png", found)
    plot(posterior_figure, root / "deepsea_posterior.png", found, cells)
    lines = [
        "# DeepSea: how far each agent gets",
        "",
        "Generated by `python -m experiments.deepsea report` from the committed run",
        "folders. Protocol: bsuite's deep_sea, sizes "
        f"{', '.join(map(str, SIZES))}, {EPISODES} episodes per size; learning time = the",
        f"first episode at which under {BAD_FRACTION:.0%} of the episodes so far missed the",
        "treasure; tuned on N = 10 with base seed 0 (3 seeds, 4 configs per agent, by mean",
        f"learning time), reported with base seed {PROTOCOL['sizes']['seed']}: "
        f"{PROTOCOL['sizes']['seeds']} seeds a cell, but at N >= {LARGE_SIZE} "
        f"{LARGE_SEEDS} first",
        f"(the CPU budget), and {PROTOCOL['sizes']['seeds']} once "
        "`python -m experiments.deepsea sizes extend=true` has run the next "
        f"{LARGE_SEEDS}: the table's seeds column says which.",
        "",
        "## Tuning (N = 10, base seed 0)",
        "",
        *tuning_table(root),
        "",
        "## Sizes",
        "",
        "![learning time against N](deepsea.png)",
        "",
        *table(found),
        "",
        "Learning time counts unsolved seeds at the budget + 1 in the median; beta, "
        "trace (of the posterior covariance, summed over actions) and KL are each "
        "seed's values at its last BLR refit, and `-` where the agent has none.",
        "",
        f"## The prior and the beta rule (N = {', '.join(map(str, PRIOR_SIZES))})",
        "",
        "ipblr differs from bdqn in two ways: the informative prior and the adaptive "
        "beta. `python -m experiments.deepsea prior` runs the other two corners, "
        "each with the tuned values of the agent whose beta rule it keeps (fixed: "
        "bdqn's sigma and beta; adaptive: ipblr's sigma), so that within a beta rule "
        "only the prior differs.",
        "",
        "![the BLR posterior at each refit](deepsea_posterior.png)",
        "",
        *factorial_table(cells),
        "",
        f"## The draw held for an episode (N = {', '.join(map(str, DRAW_SIZES))})",
        "",
        "Algorithm 1 draws new exploration noise at every env step: a Thompson draw "
        "of the head (ipblr, bdqn) or NoisyNet's noise. `python -m experiments.deepsea "
        "draw` holds one draw for the whole episode instead (`draw=episode`: one "
        "standard normal draw per episode, mapped through the current posterior), as "
        "RLSVI and Bootstrapped DQN hold theirs, with each agent's tuned values from "
        "the per-step draw (not retuned).",
        "",
        *draw_table(held, root),
        "",
        VERDICT,
        "",
    ]
    for agent in AGENTS:
        sizes = sorted(s for a, s in found if a == agent)
        if sizes:
            lines.append(
                f"- {agent}: run at N = {', '.join(map(str, sizes))}; "
                f"{reach_text(found, agent)}."
            )
    reached = [r for a in AGENTS if (r := reach(found, a)) is not None]
    if found:
        lines.append(
            "- **The largest size that any agent solves on at least half its seeds: "
            + (f"N = {max(reached)}" if reached else "none")
            + f"** (of N = {', '.join(map(str, sorted({s for _, s in found})))} run)."
        )
    for agent in ("ipblr", "bdqn"):  # what the posterior did as N grew
        sizes = sorted(
            s for a, s in found if a == agent and found[(a, s)]["diagnostics"]
        )
        if len(sizes) >= 2:
            first, last = (
                found[(agent, s)]["diagnostics"] for s in (sizes[0], sizes[-1])
            )
            lines.append(
                f"- {agent}'s posterior at its last refit, N = {sizes[0]} -> "
                f"{sizes[-1]} (medians over seeds): beta {first.get('beta', np.nan):.3g}"
                f" -> {last.get('beta', np.nan):.3g}, trace "
                f"{first.get('trace', np.nan):.3g} -> {last.get('trace', np.nan):.3g}, "
                f"KL(posterior, prior) {first.get('kl_posterior_prior', np.nan):.3g} -> "
                f"{last.get('kl_posterior_prior', np.nan):.3g}."
            )
    adaptive = {  # the cells with the adaptive beta, by size
        "ipblr's adaptive beta": {
            size: found[("ipblr", size)] for size in SIZES if ("ipblr", size) in found
        },
        "The adaptive beta with the zero prior": {
            size: cells[k]
            for size in PRIOR_SIZES
            if (k := ("zero", "adaptive", size)) in cells
        },
    }
    for what, by_size in adaptive.items():
        if by_size:
            cap = next(iter(by_size.values()))["beta_max"]
            steps = "; ".join(
                f"never at N = {size}"
                if (step := cap_step(c)) is None
                else f"at env step {step:,} at N = {size}"
                for size, c in by_size.items()
            )
            lines.append(
                f"- {what} (median over seeds) reaches its cap beta_max = {cap:.3g}: "
                f"{steps}."
            )
    rows = agent_comparison(found)
    if rows:
        lines += [
            "",
            "ipblr against bdqn (the prior and the beta rule together), learning time:",
            "",
            "| N | P(ipblr learns sooner) [95% CI] | outcome |",
            "|---|---|---|",
            *[
                f"| {r['size']} | {r['poi']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | "
                f"{r['outcome']} |"
                for r in rows
            ],
        ]
    effect = prior_effect(cells)
    if effect:
        lines += [
            "",
            "The prior alone (the beta rule held), learning time:",
            "",
            "| beta rule | N | P(informative learns sooner than zero) [95% CI] | outcome |",
            "|---|---|---|---|",
            *[
                f"| {r['rule']} | {r['size']} | {r['poi']:.2f} "
                f"[{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | {r['outcome']} |"
                for r in effect
            ],
        ]
    if rows:
        verdict = _tally(rows, "ipblr learns sooner", "ipblr learns later")
        lines += ["", f"**ipblr against bdqn: {verdict}.**"]
    if effect:
        verdict = _tally(effect, "it helps", "it hurts")
        lines += [
            "",
            f"**The informative prior alone, the beta rule held: {verdict}.**",
        ]
    episode = {(a, s): c for (a, d, s), c in held.items() if d == "episode"}
    held_rows = draw_effect(held)
    if episode:
        lines += [
            "",
            "The draw held for an episode against a draw every step (the agent "
            "and its tuned values held), learning time:",
            "",
            "| agent | N | P(held draw learns sooner) [95% CI] | outcome |",
            "|---|---|---|---|",
            *[
                f"| {r['agent']} | {r['size']} | {r['poi']:.2f} "
                f"[{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | {r['outcome']} |"
                for r in held_rows
            ],
            "",
        ]
        for agent in DRAW_AGENTS:
            rows = [r for r in held_rows if r["agent"] == agent]
            if not rows:
                continue
            verdict = _tally(rows, "the held draw learns sooner", "it learns later")
            text = reach_text(episode, agent)
            lines.append(
                f"- **{agent}, the draw held for an episode: {verdict}.** With it, "
                f"{text}."
            )
    missing = [f"N{s}-{a}" for s in SIZES for a in AGENTS if (a, s) not in found]
    if missing:
        lines += ["", f"Not finished yet: {', '.join(missing)}."]
    path = root / "REPORT.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def main(argv: Sequence[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "report":
        roots = [w.partition("=")[2] for w in argv[1:] if w.startswith("root=")]
        others = [w for w in argv[1:] if not w.startswith("root=")]
        if others:
            print(f"error: report takes only root=, got {others[0]!r}", file=sys.stderr)
            return 2
        root = Path(roots[0]) if roots else ROOT
        if not root.is_dir():
            print(f"error: no results folder {root}", file=sys.stderr)
            return 2
        print(f"wrote {write_report(root)}")
        return 0
    return paper.main(argv, DEEPSEA)


if __name__ == "__main__":
    sys.exit(main())
