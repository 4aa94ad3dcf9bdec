"""The DeepSea study's measures: each cell's learning times and BLR diagnostics, and
the comparisons of two cells' learning times."""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.command import folder, records
from experiments.command.keys import flat_static
from experiments.command.report import compare
from experiments.deepsea.settings import (
    AGENTS,
    DRAW_AGENTS,
    DRAW_SIZES,
    FACTORIAL,
    PRIOR_SIZES,
    SIZES,
    seed_learning_times,
)
from experiments.figures.parts import seed_folders
from experiments.figures.verdict import Verdict
from ipblr_jax.harness.history import first_run

# The authors' solve test (successor_uncertainties_tabular, run/__main__.py and
# environments.py is_solved): 10 greedy tests in a row that reach the treasure.
TESTS_IN_A_ROW = 10


def authors_learning_time(
    returns: Sequence[float],
    steps: Sequence[int],
    episode_steps: int,
    solve_return: float = 0.5,
    tests: int = TESTS_IN_A_ROW,
) -> int | None:
    """One seed's learning time by its authors' solve test: the training episodes
    done before the first of ``tests`` greedy tests in a row whose return reaches
    ``solve_return`` (the treasure); None if no such run.

    ``returns`` and ``steps``: each test's return and the env steps done before it;
    ``episode_steps``: the env steps of every episode. The authors' code tests before
    every 10th training episode (0, 10, 20, ...) and reports the episode of the first
    of 10 passing tests (``ep_n - 100`` once ``is_solved``, which looks at the windows
    before the newest, so it fires one test late and reports the same episode);
    a window that ends at the budget's last test counts here, not there."""
    passed = np.asarray(returns, np.float64) >= solve_return
    first = first_run(passed, tests)
    if first is None:
        return None
    return int(steps[first]) // episode_steps


def test_learning_times(out: Path) -> list[int | None] | None:
    """Per seed of a finished folder's one point: :func:`authors_learning_time`
    over its greedy tests; None where the run took no solve test
    (``solve_tests`` 0)."""
    run = records.read_json(out / folder.CONFIG)["runs"][0]
    if not run.get("solve_tests"):
        return None
    arrays = np.load(out / folder.METRICS)
    prefix = "run0/" if "run0/eval_return" in arrays else ""
    returns = arrays[prefix + "eval_return"][0]  # [S, tests] of the one point
    steps = arrays[prefix + "eval_step"]
    length = run["static"]["env"]["max_steps_in_episode"]
    return [
        authors_learning_time(
            row, steps, length, run["solve_return"], run["solve_tests"]
        )
        for row in returns
    ]


def read_cell(path: Path) -> dict | None:
    """A finished cell (its own folder, or its parts: ``parts.seed_folders``):
    ``{times, test_times, episodes, budget, wall_s, steps, diagnostics, curves,
    beta_max}``, or None when not finished.

    ``test_times``: each seed's learning time by the authors' solve test
    (:func:`test_learning_times`), None for a cell without one. ``steps``: the env
    steps of every seed, summed; ``run_s``: the seconds they took, compiling
    excluded (``wall_s``: the folder's whole wall time).

    ``diagnostics``: the median over seeds of each seed's beta, posterior trace and
    KL(posterior, prior) at its last refit. ``curves``: ``block_step`` and the median
    over seeds of beta and trace at each refit, over the refits every part ran."""
    parts = seed_folders(path)
    if not parts:
        return None
    points = [seed_learning_times(p)[0] for p in parts]
    config = records.read_json(parts[0] / folder.CONFIG)["runs"][0]
    arrays = [np.load(p / folder.METRICS) for p in parts]
    finals = {}
    curves = {}
    blocks = min(len(a["block_step"]) for a in arrays)
    for name in ("beta", "trace", "kl_posterior_prior"):
        if not all(name in a for a in arrays):
            continue  # an agent that never refits records no refit metrics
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
    summaries = [records.read_json(p / folder.SUMMARY) for p in parts]
    tests = [test_learning_times(p) for p in parts]
    return {
        "test_times": None if None in tests else [t for p in tests for t in p],
        "steps": sum(
            run["steps"] * records.read_json(p / folder.CONFIG)["runs"][0]["seeds"]
            for p, summary in zip(parts, summaries, strict=True)
            for run in summary["runs"]
        ),
        "wall_s": sum(folder.wall_seconds(summary) for summary in summaries),
        "run_s": sum(run["run_s"] for summary in summaries for run in summary["runs"]),
        "machines": [machine_text(summary.get("machine")) for summary in summaries],
        "times": [t for p in points for t in p["learning_times"]],
        "episodes": [e for p in points for e in p["episodes"]],
        "budget": config["episodes"],
        "diagnostics": finals,
        "curves": curves,
        "beta_max": flat_static(config["static"]).get("beta_max"),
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
            for draw, path in draw_paths(root, agent, size).items():
                found = read_cell(path)
                if found is not None:
                    out[(agent, draw, size)] = found
    return out


def draw_paths(root: Path, agent: str, size: int) -> dict[str, Path]:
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
    if not hit.size:
        return None
    return int(cell["curves"]["block_step"][hit[0]])


def solved_and_median(cell: Mapping) -> tuple[str, str]:
    """``"solved/seeds"`` and the median learning time (unsolved at the budget + 1:
    ``> budget`` when the median is unsolved)."""
    solved = sum(t is not None for t in cell["times"])
    median = np.median(scored(cell))
    text = f"{median:.0f}" if median <= cell["budget"] else f"> {cell['budget']}"
    return f"{solved}/{len(cell['times'])}", text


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


def half_solved(cell: Mapping) -> bool:
    """Whether at least half of the cell's seeds solved."""
    solved = sum(t is not None for t in cell["times"])
    return solved * 2 >= len(cell["times"])


def reach(found: Mapping[tuple[str, int], dict], agent: str) -> int | None:
    """The largest size at which at least half of the agent's seeds solved."""
    sizes = [size for (a, size), r in found.items() if a == agent and half_solved(r)]
    return max(sizes) if sizes else None


def reach_text(found: Mapping[tuple[str, int], dict], agent: str) -> str:
    """``reach`` in words, for the verdict lines."""
    got = reach(found, agent)
    if got is None:
        return "no size is solved by at least half its seeds"
    return f"the largest size solved by at least half its seeds is N = {got}"


def scored(cell: Mapping) -> np.ndarray:
    """``[S]`` learning times, an unsolved seed at the budget + 1."""
    return np.array(
        [cell["budget"] + 1 if t is None else t for t in cell["times"]], float
    )


NEITHER = "neither solves"  # the outcome when no seed of either cell solved


def sooner(x: Mapping, y: Mapping) -> dict:
    """P(cell ``x``'s seeds learn sooner than ``y``'s) [95% CI] and the outcome:
    better, worse, tie, or ``NEITHER`` when no seed of either solved (no evidence
    either way, as the P of 0.5 [0.5, 0.5] there would hide)."""
    out = compare(scored(x), scored(y), lower_is_better=True)
    if all(t is None for t in [*x["times"], *y["times"]]):
        out["outcome"] = NEITHER
    return out


def sooner_columns(row: Mapping) -> str:
    """A :func:`sooner` row's table columns: ``P [95% CI] | outcome |``."""
    low, high = row["ci"]
    return f"{row['poi']:.2f} [{low:.2f}, {high:.2f}] | {row['outcome']} |"


def agent_comparison(found) -> list[dict]:
    """ipblr against bdqn per size (the prior and the beta rule together): P(ipblr
    learns sooner), unsolved = budget + 1."""
    rows = []
    for size in SIZES:
        if ("ipblr", size) in found and ("bdqn", size) in found:
            comparison = sooner(found[("ipblr", size)], found[("bdqn", size)])
            rows.append({"size": size, **comparison})
    return rows


def prior_effect(cells) -> list[dict]:
    """Per beta rule and size of :func:`factorial`: P(the informative prior learns
    sooner than the zero prior), the beta rule held."""
    rows = []
    for rule in ("fixed", "adaptive"):
        for size in PRIOR_SIZES:
            informative = ("informative", rule, size)
            zero = ("zero", rule, size)
            if informative in cells and zero in cells:
                comparison = sooner(cells[informative], cells[zero])
                rows.append({"rule": rule, "size": size, **comparison})
    return rows


def draw_effect(cells) -> list[dict]:
    """Per agent and size of :func:`draws`: P(the draw held for an episode learns
    sooner than a draw every step)."""
    rows = []
    for agent in DRAW_AGENTS:
        for size in DRAW_SIZES:
            episode = (agent, "episode", size)
            step = (agent, "step", size)
            if episode in cells and step in cells:
                comparison = sooner(cells[episode], cells[step])
                rows.append({"agent": agent, "size": size, **comparison})
    return rows


TALLY_RULE = (
    "per comparison, P(X learns sooner than Y) with its 95% CI: better above 0.5, "
    "worse below, else tied; the verdict is the side with more comparisons, else no "
    "measurable difference (a size where neither solves a seed is not compared)"
)


def tally(claim: str, rows: Sequence[Mapping], better: str, worse: str) -> Verdict:
    """``claim``'s verdict: ``better``, ``worse`` or no measurable difference, by the
    count of better against worse comparisons, with the counts as its reason."""
    outcomes = [r["outcome"] for r in rows]
    n_better = outcomes.count("better")
    n_worse = outcomes.count("worse")
    if n_better > n_worse:
        word = better
    elif n_worse > n_better:
        word = worse
    else:
        word = "no measurable difference"
    neither = outcomes.count(NEITHER)
    reason = (
        f"{n_better} better, {n_worse} worse, {outcomes.count('tie')} tied, "
        f"of {len(outcomes) - neither} comparisons where a seed solved; in "
        f"{neither} more neither solves"
    )
    return Verdict(claim, TALLY_RULE, tuple(rows), word, reason)


CELL_COLUMNS = (
    "seeds | solved | median learning time | median final beta | median final trace |"
)


def cell_columns(cell: Mapping | None) -> str:
    """A cell's :data:`CELL_COLUMNS` (``-``: no BLR head), or ``not run yet``."""
    if cell is None:
        return "not run yet |||||"
    solved, text = solved_and_median(cell)
    diagnostics = cell["diagnostics"]
    values = []
    for name in ("beta", "trace"):
        if name in diagnostics:
            values.append(f"{diagnostics[name]:.3g}")
        else:
            values.append("-")
    finals = " | ".join(values)
    return f"{len(cell['times'])} | {solved} | {text} | {finals} |"
