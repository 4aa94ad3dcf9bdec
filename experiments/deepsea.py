"""Deep exploration on DeepSea (bsuite's ``deep_sea`` protocol), for every agent.

    python -m experiments.deepsea tuning     # N = 10, 4 configs per agent, base seed 0, 3 seeds
    python -m experiments.deepsea sizes      # N in {10, 14, 20, 30, 40, 50} x 4 agents, 10 seeds (5 at N >= 30)
    python -m experiments.deepsea sizes extend=true  # the next 5 seeds at N >= 30
    python -m experiments.deepsea report     # results/deepsea/REPORT.md and deepsea.png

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
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments import folder, paper
from experiments.paper import EXTENSION, Cell, Suite, _cell
from ipblr_jax.history import BAD_FRACTION, learning_time

ROOT = Path("results") / "deepsea"
FIGURES = ("tuning", "sizes")
AGENTS = tuple(paper.TUNING_GRID)
SIZES = (10, 14, 20, 30, 40, 50)
TUNING_SIZE = 10
EPISODES = 10_000
SOLVE_RETURN = 0.5  # the treasure is 1 (less a 0.01 cost per right move), else <= 0
BUFFER_SIZE = 10_000
PROTOCOL = {
    "tuning": {"seeds": 3, "seed": 0},
    "sizes": {"seeds": 10, "seed": 10000},
}
# The CPU budget: an agent that never solves costs 10,000 x N steps a seed, about
# 70 min for 10 seeds at N = 50 here. From this size on a cell runs 5 seeds first;
# `sizes extend=true` adds the next 5 (folder <cell>-more), as the budget allows.
LARGE_SIZE = 30
LARGE_SEEDS = 5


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


def results(root: Path) -> dict[tuple[str, int], dict]:
    """``{(agent, size): {times, episodes, budget, diagnostics}}`` of finished cells."""
    out = {}
    for size in SIZES:
        for agent in AGENTS:
            path = root / "sizes" / f"N{size}-{agent}"
            if not (path / folder.SUMMARY).is_file():
                continue
            more = path.with_name(path.name + EXTENSION)
            parts = [path] + [more] * (more / folder.SUMMARY).is_file()
            points = [seed_learning_times(p)[0] for p in parts]
            config = folder.read_json(path / folder.CONFIG)["runs"][0]
            finals = {}  # [S] per diagnostic: each seed's value at its last block
            for p in parts:
                arrays = np.load(p / folder.METRICS)
                for name in ("beta", "trace", "kl_posterior_prior"):
                    values = arrays[name][0]  # [S, B]
                    if values.size:
                        finals.setdefault(name, []).append(values[:, -1])
            diagnostics = {
                name: float(np.nanmedian(np.concatenate(v)))
                for name, v in finals.items()
                if np.isfinite(np.concatenate(v)).any()
            }
            wall = sum(
                folder.wall_seconds(folder.read_json(p / folder.SUMMARY)) for p in parts
            )
            out[(agent, size)] = {
                "wall_s": wall,
                "times": [t for p in points for t in p["learning_times"]],
                "episodes": [e for p in points for e in p["episodes"]],
                "budget": config["episodes"],
                "diagnostics": diagnostics,
            }
    return out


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
        times = [t for t in r["times"] if t is not None]
        solved = f"{len(times)}/{len(r['times'])}"
        scored = [r["budget"] + 1 if t is None else t for t in r["times"]]
        median = np.median(scored)
        text = f"{median:.0f}" if median <= r["budget"] else f"> {r['budget']}"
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
    return lines


def reach(found: Mapping[tuple[str, int], dict], agent: str) -> int | None:
    """The largest size at which at least half of the agent's seeds solved."""
    sizes = [
        size
        for (a, size), r in found.items()
        if a == agent and sum(t is not None for t in r["times"]) * 2 >= len(r["times"])
    ]
    return max(sizes) if sizes else None


def prior_comparison(found) -> list[dict]:
    """ipblr against bdqn per size: P(ipblr learns sooner), unsolved = budget + 1."""
    from experiments.reproduction import compare

    rows = []
    for size in SIZES:
        if ("ipblr", size) in found and ("bdqn", size) in found:
            x, y = (
                np.array(
                    [r["budget"] + 1 if t is None else t for t in r["times"]], float
                )
                for r in (found[("ipblr", size)], found[("bdqn", size)])
            )
            rows.append({"size": size, **compare(x, y, lower_is_better=True)})
    return rows


def plot(found, path: Path) -> None:
    """Saves :func:`figure` to ``path``."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    fig = figure(found)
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


def write_report(root: Path) -> Path:
    found = results(root)
    plot(found, root / "deepsea.png")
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
        VERDICT,
        "",
    ]
    for agent in AGENTS:
        sizes = sorted(s for a, s in found if a == agent)
        if sizes:
            got = reach(found, agent)
            lines.append(
                f"- {agent}: run at N = {', '.join(map(str, sizes))}; solved by at least "
                f"half its seeds up to N = {got if got is not None else 'none'}."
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
    rows = prior_comparison(found)
    if rows:
        lines += [
            "",
            "Informative prior (ipblr) against the zero prior (bdqn), learning time:",
            "",
            "| N | P(ipblr learns sooner) [95% CI] | outcome |",
            "|---|---|---|",
            *[
                f"| {r['size']} | {r['poi']:.2f} [{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | "
                f"{r['outcome']} |"
                for r in rows
            ],
        ]
        outcomes = [r["outcome"] for r in rows]
        verdict = (
            "helps"
            if outcomes.count("better") > outcomes.count("worse")
            else "hurts"
            if outcomes.count("worse") > outcomes.count("better")
            else "makes no measurable difference"
        )
        lines += [
            "",
            f"**Verdict so far: the informative prior {verdict}** at the sizes run "
            f"({outcomes.count('better')} better, {outcomes.count('worse')} worse, "
            f"{outcomes.count('tie')} tie).",
        ]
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
