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
    reach,
    read_cell,
    sooner,
    tally,
)
from experiments.deepsea.settings import CONTROL, EPISODES, score, seed_learning_times

NAMES = {
    "": "as is",
    "-hyperprior": "+ hyperprior",
    "-targets": "+ draw targets",
    "-both": "+ both",
}
GOAL_SIZE = 20


def deep_cells(root: Path) -> dict[tuple[str, str, int], dict]:
    """``{(agent, suffix, size): read_cell(...)}`` of the deep figure's finished cells."""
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
            lines.append(
                f"| {name} | " + cell_columns(read_cell(root / "pilot" / name))
            )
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
        scores = "; ".join(
            f"nu={p['hparams']['beta_prior_nu']:g}: "
            f"{score(p['learning_times'], EPISODES):.0f}"
            for p in points
        )
        lines.append(
            f"- {agent} (mean learning time): {scores}; chosen nu = "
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
                lines.append(
                    f"| {agent} | {NAMES[suffix]} | {size} | "
                    + cell_columns(cells.get((agent, suffix, size)))
                )
    for size in DEEP_SIZES:
        lines.append(
            f"| {CONTROL} (control) | as is | {size} | "
            + cell_columns(ctl.get((CONTROL, size)))
        )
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
    return [
        {
            "agent": agent,
            "suffix": suffix,
            "size": size,
            **sooner(cells[(agent, suffix, size)], cells[(agent, "", size)]),
        }
        for agent in DEEP_AGENTS
        for suffix in list(SERIES)[1:]
        for size in DEEP_SIZES
        if (agent, suffix, size) in cells and (agent, "", size) in cells
    ]


def option_table(rows: list[dict]) -> list[str]:
    return [
        "Each option against the agent as is, learning time:",
        "",
        "| agent | series | N | P(it learns sooner) [95% CI] | outcome |",
        "|---|---|---|---|---|",
        *(
            f"| {r['agent']} | {NAMES[r['suffix']]} | {r['size']} | {r['poi']:.2f} "
            f"[{r['ci'][0]:.2f}, {r['ci'][1]:.2f}] | {r['outcome']} |"
            for r in rows
        ),
    ]


def deep_lines(root: Path) -> list[str]:
    """The verdict: each option against the agent as is (its table, then a line per
    series), each agent's reach per series, and the goal."""
    cells = deep_cells(root)
    if not cells:
        return ["", "- The deep-exploration options have not run yet."]
    effect = option_effect(cells)
    lines = [""] + (option_table(effect) + [""] if effect else [])
    for agent in DEEP_AGENTS:
        for suffix in list(SERIES)[1:]:
            rows = [r for r in effect if r["agent"] == agent and r["suffix"] == suffix]
            if rows:
                verdict = tally(rows, "it learns sooner", "it learns later")
                lines.append(
                    f"- **{agent} {NAMES[suffix]}, against as is: {verdict}.**"
                )
        reaches = []
        for suffix in SERIES:
            by_size = {
                (agent, size): c
                for (a, s, size), c in cells.items()
                if a == agent and s == suffix
            }
            got = reach(by_size, agent)
            if by_size:
                reaches.append(
                    f"{NAMES[suffix]} {'none' if got is None else f'N = {got}'}"
                )
        if reaches:
            lines.append(
                f"- {agent}, the largest size at least half its seeds solve: "
                + "; ".join(reaches)
                + "."
            )
    return lines + goal_lines(cells)


def goal_lines(cells: Mapping) -> list[str]:
    """Whether a BLR series solves N = GOAL_SIZE on at least half its seeds."""
    if not cells:
        return ["- The deep-exploration options have not run yet."]
    reached = [
        (agent, suffix)
        for agent in DEEP_AGENTS
        for suffix in SERIES
        if (c := cells.get((agent, suffix, GOAL_SIZE))) is not None
        and sum(t is not None for t in c["times"]) * 2 >= len(c["times"])
    ]
    return [
        f"- **The goal (a BLR agent solving N = {GOAL_SIZE} on at least half its "
        "seeds): "
        + (
            "met by " + ", ".join(f"{a} {NAMES[s]}" for a, s in reached)
            if reached
            else "not met by any series run"
        )
        + ".**"
    ]
