"""The report's section on the deep-exploration options of the BLR head: the pilot,
the hyperprior's tuning, the 2 x 2 per agent beside bootdqn, and the verdict."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from experiments.deepsea.deep import (
    DEEP_AGENTS,
    DEEP_SIZES,
    NU_GRID,
    PILOT_SIZES,
    PILOT_TARGETS,
    S0,
    SERIES,
    pilot_choice,
    tuned_nu,
)
from experiments.deepsea.measures import (
    CELL_COLUMNS,
    cell_columns,
    half_solved,
    reach,
    read_cell,
    sooner,
    sooner_columns,
    tally,
)
from experiments.deepsea.settings import CONTROL, EPISODES, score, seed_learning_times

NAMES = {
    "": "as is",
    "-hyperprior": "+ hyperprior",
    "-targets": "+ draw targets",
    "-both": "+ both",
}
OPTIONS = list(SERIES)[1:]  # the series with an option on
GOAL_SIZE = 20


def deep_cells(root: Path) -> dict[tuple[str, str, int], dict]:
    """``{(agent, suffix, size): read_cell(...)}`` of the deep figure's finished
    cells."""
    out = {}
    for size in DEEP_SIZES:
        for agent in DEEP_AGENTS:
            for suffix in SERIES:
                found = read_cell(root / "deep" / f"N{size}-{agent}{suffix}")
                if found is not None:
                    out[(agent, suffix, size)] = found
    return out


def pilot_lines(root: Path) -> list[str]:
    """The pilot's cells and the hyperprior's tuning, with what each chose."""
    lines = [
        "| pilot cell | seeds | solved | median learning time | median final beta | "
        "median final trace |",
        "|---|---|---|---|---|---|",
    ]
    for size in PILOT_SIZES:
        for targets in PILOT_TARGETS:
            name = f"N{size}-ipblr-{targets}"
            columns = cell_columns(read_cell(root / "pilot" / name))
            lines.append(f"| {name} | {columns}")
    try:
        choice = pilot_choice(root)
        lines += [
            "",
            f"The pilot's choice (lower mean learning time): `targets={choice}`.",
        ]
    except ValueError:
        lines += ["", "The pilot has not finished: the deep figure cannot run yet."]
    lines += [
        "",
        f"The hyperprior's tuning (N = 10, s0 = {S0:g}, nu in {list(NU_GRID)}):",
        "",
    ]
    for agent in DEEP_AGENTS:
        out = root / "pilot" / f"N10-{agent}-hyperprior"
        try:
            points = seed_learning_times(out)
        except (OSError, ValueError):
            lines.append(f"- {agent}: not run yet.")
            continue
        scores = []
        for point in points:
            nu = point["hparams"]["beta_prior_nu"]
            scores.append(f"nu={nu:g}: {score(point['learning_times'], EPISODES):.0f}")
        lines.append(
            f"- {agent} (mean learning time): {'; '.join(scores)}; chosen nu = "
            f"{tuned_nu(root, agent):g}."
        )
    return lines


def deep_table(cells: Mapping, ctl: Mapping) -> list[str]:
    lines = [
        f"| agent | series | N | {CELL_COLUMNS}",
        "|---|---|---|---|---|---|---|---|",
    ]
    for agent in DEEP_AGENTS:
        for suffix in SERIES:
            for size in DEEP_SIZES:
                columns = cell_columns(cells.get((agent, suffix, size)))
                lines.append(f"| {agent} | {NAMES[suffix]} | {size} | {columns}")
    for size in DEEP_SIZES:
        columns = cell_columns(ctl.get((CONTROL, size)))
        lines.append(f"| {CONTROL} (control) | as is | {size} | {columns}")
    return lines


def deep_section(root: Path, ctl: Mapping) -> list[str]:
    """The report's section, up to the verdict."""
    return [
        "## The BLR head made to explore deeply",
        "",
        "Two options of the BLR agents (docs/deviations.md items 16 and 19): a "
        "hyperprior on beta (`beta_prior_nu`, `beta_prior_s0`), which keeps the "
        "adaptive beta from collapsing the posterior before any reward, and targets "
        "from one posterior draw of the head per refit (`targets`), which carries the "
        "uncertainty down the chain. `python -m experiments.deepsea pilot` picks the "
        "draw-target variant and tunes nu on the tuning seeds; `python -m "
        "experiments.deepsea deep` runs the 2 x 2 per agent at N = "
        f"{', '.join(map(str, DEEP_SIZES))}, every cell with the draw held for an "
        "episode and the mapping per seed, beside bootdqn's control cells.",
        "",
        *pilot_lines(root),
        "",
        *deep_table(deep_cells(root), ctl),
    ]


def option_effect(cells: Mapping) -> list[dict]:
    """Per agent, option series and size: P(the series learns sooner than the agent
    as is) [95% CI], unsolved = budget + 1."""
    rows = []
    for agent in DEEP_AGENTS:
        for suffix in OPTIONS:
            for size in DEEP_SIZES:
                option = (agent, suffix, size)
                as_is = (agent, "", size)
                if option in cells and as_is in cells:
                    comparison = sooner(cells[option], cells[as_is])
                    rows.append(
                        {"agent": agent, "suffix": suffix, "size": size, **comparison}
                    )
    return rows


def option_table(rows: list[dict]) -> list[str]:
    lines = [
        "Each option against the agent as is, learning time:",
        "",
        "| agent | series | N | P(it learns sooner) [95% CI] | outcome |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        columns = sooner_columns(r)
        lines.append(f"| {r['agent']} | {NAMES[r['suffix']]} | {r['size']} | {columns}")
    return lines


def deep_lines(root: Path) -> list[str]:
    """The verdict: each option against the agent as is (its table, then a line per
    series), each agent's reach per series, and the goal."""
    cells = deep_cells(root)
    if not cells:
        return ["", "- The deep-exploration options have not run yet."]
    effect = option_effect(cells)
    lines = [""]
    if effect:
        lines += [*option_table(effect), ""]
    for agent in DEEP_AGENTS:
        for suffix in OPTIONS:
            rows = [r for r in effect if r["agent"] == agent and r["suffix"] == suffix]
            if rows:
                claim = f"{agent} {NAMES[suffix]}, against as is"
                verdict = tally(claim, rows, "it learns sooner", "it learns later")
                lines.append(f"- {verdict.statement()}")
        reaches = _reaches(cells, agent)
        if reaches:
            lines.append(
                f"- {agent}, the largest size at least half its seeds solve: "
                f"{'; '.join(reaches)}."
            )
    return lines + goal_lines(cells)


def _reaches(cells: Mapping, agent: str) -> list[str]:
    """Each series' :func:`reach` in words (``+ hyperprior N = 14``), of the series
    that have a finished cell."""
    out = []
    for suffix in SERIES:
        by_size = {
            (agent, size): c
            for (a, s, size), c in cells.items()
            if a == agent and s == suffix
        }
        if by_size:
            got = reach(by_size, agent)
            out.append(f"{NAMES[suffix]} {'none' if got is None else f'N = {got}'}")
    return out


def goal_lines(cells: Mapping) -> list[str]:
    """Whether a BLR series solves N = GOAL_SIZE on at least half its seeds."""
    if not cells:
        return ["- The deep-exploration options have not run yet."]
    reached = []
    for agent in DEEP_AGENTS:
        for suffix in SERIES:
            cell = cells.get((agent, suffix, GOAL_SIZE))
            if cell is not None and half_solved(cell):
                reached.append(f"{agent} {NAMES[suffix]}")
    if reached:
        met = "met by " + ", ".join(reached)
    else:
        met = "not met by any series run"
    return [
        f"- **The goal (a BLR agent solving N = {GOAL_SIZE} on at least half its "
        f"seeds): {met}.**"
    ]
