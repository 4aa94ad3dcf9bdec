"""The report's section on Successor Uncertainties at its authors' protocol (the
``authors`` figure, :mod:`experiments.deepsea.authors`): the protocol's table beside
the authors' code and bootdqn, the goal's verdict, the readings, the one-factor
ablation, stochastic DeepSea and the cost."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from experiments.deepsea import authors
from experiments.deepsea.measures import (
    half_solved,
    read_cell,
    scored,
    solved_and_median,
    sooner,
)
from experiments.deepsea.settings import CONTROL
from experiments.deepsea.stochastic import final_treasure
from experiments.figures.verdict import Verdict

# The authors' code's speed at N = 20 (their runs of the table, one seed a process,
# PyTorch on one core of a 2-core CPU), env steps a second, and the target for su
# here: at least this many times that per core, summed over its seeds.
AUTHORS_STEPS_PER_S = (27, 75)
SPEED_TARGET = 20
CORES = 2  # the CPU that ran the committed cells (each folder's machine record)


def found(root: Path) -> dict[str, dict]:
    """``{cell name: read_cell(...)}`` of the figure's finished cells."""
    out = {}
    for cell in authors.cells("authors"):
        got = read_cell(root / "authors" / cell.name)
        if got is not None:
            out[cell.name] = got
    return out


def by_test(cell: Mapping) -> dict:
    """``cell`` with its authors'-count learning times as its ``times`` (for
    :func:`solved_and_median`, :func:`scored` and :func:`sooner`)."""
    return {**cell, "times": cell["test_times"]}


def protocol_name(size: int, reading: str = authors.PRIMARY) -> str:
    suffix = "" if reading == authors.PRIMARY else f"-{reading}"
    return f"N{size}-su-authors{suffix}"


def authors_median_text(size: int) -> str:
    """The authors' code's median at ``size`` (their N), with its seeds' times."""
    if size not in authors.AUTHORS_TABLE:
        return "-"
    times = ", ".join(f"{t:,}" for t in authors.AUTHORS_TABLE[size])
    return f"{authors.AUTHORS_MEDIAN[size]:,} ({times})"


def protocol_table(cells: Mapping[str, dict], ctl: Mapping) -> list[str]:
    """Per size: su's seeds solved and median learning time by each count, the
    authors' code's, and bootdqn's (bsuite's count, its control cells)."""
    lines = [
        "| N | su solved (authors' test) | su median (authors' count) "
        "| authors' code, their N (median; seeds) | su solved (bsuite) "
        "| su median (bsuite) | bootdqn solved | bootdqn median (bsuite) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for size in authors.SIZES:
        cell = cells.get(protocol_name(size))
        if cell is None:
            lines.append(f"| {size} | not run yet | | {authors_median_text(size)} |")
            continue
        test_solved, test_median = solved_and_median(by_test(cell))
        solved, median = solved_and_median(cell)
        control = ctl.get((CONTROL, size))
        boot = solved_and_median(control) if control else ("-", "-")
        lines.append(
            f"| {size} | {test_solved} | {test_median} | {authors_median_text(size)} "
            f"| {solved} | {median} | {boot[0]} | {boot[1]} |"
        )
    return lines


GOAL_RULE = (
    "at its authors' protocol su solves every size on at least half its seeds, "
    f"with a median learning time (the authors' count, unsolved seeds at the budget "
    f"+ 1) at most {authors.GOAL_RATIO:g}x the authors' code's median at N = "
    f"{', '.join(map(str, authors.AUTHORS_MEDIAN))}"
)


def goal(cells: Mapping[str, dict]) -> Verdict:
    """The goal stated before the runs (:data:`GOAL_RULE`), over the finished
    sizes."""
    rows, missed = [], []
    for size in authors.SIZES:
        cell = cells.get(protocol_name(size))
        if cell is None:
            continue
        tested = by_test(cell)
        row = {"size": size, "half": half_solved(tested)}
        if size in authors.AUTHORS_MEDIAN:
            median = float(np.median(scored(tested)))
            row["ratio"] = median / authors.AUTHORS_MEDIAN[size]
        row["met"] = row["half"] and row.get("ratio", 0) <= authors.GOAL_RATIO
        rows.append(row)
        if not row["met"]:
            missed.append(row)
    claim = "su at its authors' protocol explores as deeply as their code"
    if not rows:
        return Verdict(claim, GOAL_RULE, (), "pending", "no size has finished")
    sizes = ", ".join(str(r["size"]) for r in rows)
    pending = [s for s in authors.SIZES if protocol_name(s) not in cells]
    tail = f"; N = {', '.join(map(str, pending))} not run yet" if pending else ""
    if not missed:
        outcome = "pending" if pending else "holds"
        return Verdict(
            claim, GOAL_RULE, tuple(rows), outcome, f"met at N = {sizes}{tail}"
        )
    first = missed[0]
    why = (
        "solved on fewer than half its seeds"
        if not first["half"]
        else f"median learning time {first['ratio']:.2f}x the authors' code's"
    )
    met = [str(r["size"]) for r in rows if r["met"]]
    where = f"met at N = {', '.join(met)}" if met else "met at no size"
    outcome = "partly" if met else "does not hold"
    reason = f"{where}; first missed at N = {first['size']}: {why}{tail}"
    return Verdict(claim, GOAL_RULE, tuple(rows), outcome, reason)


def comparison_cells(size: int) -> list[tuple[str, str]]:
    """``(label, cell name)`` of the ablation's rows at ``size``: each factor, then
    each other reading."""
    rows = []
    for factor, values in authors.ABLATION.items():
        words = " ".join(f"{k}={v}" for k, v in values.items())
        if factor == "first":
            words = "su's warm-up of 100 steps (whole episodes)"
        rows.append((f"{factor}: {words}", f"N{size}-su-authors-{factor}"))
    for reading, values in authors.READINGS.items():
        if reading != authors.PRIMARY:
            words = " ".join(f"{k}={v:g}" for k, v in values.items())
            rows.append((f"reading {reading}: {words}", protocol_name(size, reading)))
    return rows


def ablation_table(cells: Mapping[str, dict]) -> list[str]:
    """One row per factor: at each ablation size, solved and the median (the
    authors' count), and P(it learns sooner than the protocol) [95% CI]."""
    sizes = authors.ABLATION_SIZES
    head = "| changed to su's default |" + "".join(
        f" N = {size} solved | median | P(sooner than the protocol) [95% CI] |"
        for size in sizes
    )
    lines = [head, "|---|" + "---|---|---|" * len(sizes)]
    row = "| none (the protocol) |"
    for size in sizes:
        cell = cells.get(protocol_name(size))
        if cell is None:
            row += " not run yet | | |"
        else:
            row += " {} | {} | |".format(*solved_and_median(by_test(cell)))
    lines.append(row)
    for entries in zip(*(comparison_cells(size) for size in sizes), strict=True):
        row = f"| {entries[0][0]} |"
        for size, (_, name) in zip(sizes, entries, strict=True):
            cell, base = cells.get(name), cells.get(protocol_name(size))
            if cell is None:
                row += " not run yet | | |"
                continue
            solved, median = solved_and_median(by_test(cell))
            if base is None:
                row += f" {solved} | {median} | |"
                continue
            got = sooner(by_test(cell), by_test(base))
            low, high = got["ci"]
            row += f" {solved} | {median} | {got['poi']:.2f} [{low:.2f}, {high:.2f}] |"
        lines.append(row)
    return lines


ABLATION_RULE = (
    "a factor carries deep exploration where, set to su's default, su solves fewer "
    "than half its seeds at a size where the protocol solves at least half; it slows "
    "it where, at a size, P(it learns sooner than the protocol) has its 95% CI below "
    "0.5; it speeds it up where that CI is above 0.5; else it is neutral there"
)


def ablation_reading(cells: Mapping[str, dict]) -> list[str]:
    """Each ablation row's role by :data:`ABLATION_RULE` at the sizes it ran, and
    whether the expectation (:data:`authors.EXPECTED_CARRIERS`) held."""
    roles: dict[str, list[str]] = {}
    carriers = set()
    for size in authors.ABLATION_SIZES:
        base = cells.get(protocol_name(size))
        if base is None:
            continue
        for label, name in comparison_cells(size):
            cell = cells.get(name)
            if cell is None:
                continue
            factor = label.split(":")[0]
            tested = by_test(cell)
            if half_solved(by_test(base)) and not half_solved(tested):
                role = "carries it"
                carriers.add(factor)
            else:
                low, high = sooner(tested, by_test(base))["ci"]
                role = "neutral"
                if high < 0.5:
                    role = "slows it"
                elif low > 0.5:
                    role = "speeds it up"
            roles.setdefault(factor, []).append(f"{role} at N = {size}")
    if not roles:
        return ["- The ablation has not run yet."]
    parts = [f"{factor} {', '.join(found)}" for factor, found in roles.items()]
    expected = set(authors.EXPECTED_CARRIERS)
    pending = sorted(
        {
            label.split(":")[0]
            for size in authors.ABLATION_SIZES
            for label, name in comparison_cells(size)
            if name not in cells or protocol_name(size) not in cells
        }
    )
    held = "held" if carriers == expected else "did not hold"
    if pending and carriers <= expected:
        held = "is pending"
    return [
        f"- **What carries su's deep exploration: "
        f"{', '.join(sorted(carriers)) or 'no factor'}** "
        f"({'; '.join(parts)}). Rule, written once the first rows at N = 20 had "
        f"run and before any at N = 30: {ABLATION_RULE}.",
        f"  The expectation stated before the runs, that it depends on "
        f"{' and '.join(authors.EXPECTED_CARRIERS)}, {held}"
        + (f" ({', '.join(pending)}: not every size run yet)." if pending else "."),
    ]


def psi_table(cells: Mapping[str, dict]) -> list[str]:
    """One row per psi: the table (the protocol), the MLP (the ablation's psi row)
    and each network design; at each of :data:`authors.PSI_SIZES` its seeds solved,
    its median (the authors' count) and P(it learns sooner than the table)."""
    sizes = authors.PSI_SIZES
    head = "| psi |" + "".join(
        f" N = {size} solved | median | P(sooner than the table) [95% CI] |"
        for size in sizes
    )
    lines = [head, "|---|" + "---|---|---|" * len(sizes)]
    rows = [("table (the protocol)", lambda size: protocol_name(size))]
    rows.append(("mlp (su's default)", lambda size: f"N{size}-su-authors-psi"))
    for design in authors.PSI_DESIGNS:
        rows.append((design, lambda size, d=design: f"N{size}-su-authors-psi-{d}"))
    for label, name_at in rows:
        row = f"| {label} |"
        for size in sizes:
            cell, base = cells.get(name_at(size)), cells.get(protocol_name(size))
            if cell is None:
                row += " - | | |"
                continue
            solved, median = solved_and_median(by_test(cell))
            if base is None or cell is base:
                row += f" {solved} | {median} | |"
                continue
            got = sooner(by_test(cell), by_test(base))
            low, high = got["ci"]
            row += f" {solved} | {median} | {got['poi']:.2f} [{low:.2f}, {high:.2f}] |"
        lines.append(row)
    return lines


def cost_lines(cells: Mapping[str, dict], ctl: Mapping) -> list[str]:
    """Each protocol cell's wall time and env steps a second summed over its seeds
    (compiling left out), beside bootdqn's cell at the size, and the ratio to the
    authors' code."""
    lines = [
        "| N | su wall time | su env steps/s (all seeds) | bootdqn wall time "
        "| bootdqn env steps/s |",
        "|---|---|---|---|---|",
    ]
    for size in authors.SIZES:
        cell = cells.get(protocol_name(size))
        if cell is None:
            continue
        control = ctl.get((CONTROL, size))
        boot = "- | -"
        if control is not None:
            boot = (
                f"{control['wall_s'] / 60:.1f} min | "
                f"{control['steps'] / control['run_s']:,.0f}"
            )
        lines.append(
            f"| {size} | {cell['wall_s'] / 60:.1f} min "
            f"| {cell['steps'] / cell['run_s']:,.0f} | {boot} |"
        )
    cell = cells.get(protocol_name(authors.READING_SIZE))
    if cell is not None:
        per_core = cell["steps"] / cell["run_s"] / CORES
        low, high = (per_core / rate for rate in reversed(AUTHORS_STEPS_PER_S))
        # met only at 20x their fastest seed's rate too
        verdict = "met" if low >= SPEED_TARGET else "missed"
        slow, fast = AUTHORS_STEPS_PER_S
        lines += [
            "",
            f"At N = {authors.READING_SIZE}, su runs {per_core:,.0f} env steps a "
            f"second per core (its {CORES} cores' sum halved), {low:.0f} to "
            f"{high:.0f}x the authors' code's {slow} to {fast} on one core: the "
            f"target of {SPEED_TARGET}x (of their fastest) is {verdict}. The steps a "
            "second leave compiling out; the wall times hold it, and the checkpoint "
            "every 10 episodes; the cells stop once every seed has solved by both "
            "counts.",
        ]
    return lines


def stochastic_lines(
    root: Path, cells: Mapping[str, dict], noisy: Mapping
) -> list[str]:
    """su at its authors' protocol on stochastic DeepSea beside bootdqn's stochastic
    cells (bsuite's flags, the same budget)."""
    lines = []
    for size in authors.STOCHASTIC_SIZES:
        name = f"stochastic-N{size}-su-authors"
        cell = cells.get(name)
        if cell is None:
            lines.append(f"- N = {size}: not run yet.")
            continue
        solved, median = solved_and_median(cell)
        treasure = np.mean(final_treasure(root / "authors" / name))
        text = (
            f"- N = {size}: su at its authors' protocol solves {solved} (median "
            f"{median}), the treasure in {treasure:.0%} of its last episodes"
        )
        control = noisy.get((CONTROL, size))
        if control is not None:
            boot, boot_median = solved_and_median(control)
            got = sooner(cell, control)
            low, high = got["ci"]
            text += (
                f"; bootdqn {boot} (median {boot_median}), the treasure in "
                f"{np.mean(control['treasure']):.0%}; P(su learns sooner) = "
                f"{got['poi']:.2f} [{low:.2f}, {high:.2f}]"
            )
        lines.append(text + " (bsuite's count on its flags).")
    return lines


def authors_section(root: Path, ctl: Mapping, noisy: Mapping) -> list[str]:
    """The report's section on su at its authors' protocol."""
    cells = found(root)
    verdict = goal(cells)
    return [
        "## Successor Uncertainties at its authors' protocol",
        "",
        "`python -m experiments.deepsea authors` runs su as its authors' tabular "
        "DeepSea code does (`ipblr_jax.agents.su.AUTHORS`: psi a table initialised "
        "to 1, ties broken at random, targets from the online networks, 40 Adam "
        "steps at each episode's end and none within it, their phi initialisation, "
        "gamma 1, prior 1, learning from the first episode's end), in master's "
        "reading of the noise and the bootstrap policy's spread (noise variance 1, "
        "the spread scaled by 5: the runs of the authors' table), with bsuite's "
        "mapping per seed, base seed 10000 and bsuite's budget of 10,000 episodes. "
        "Each cell gives both learning times: bsuite's, and the authors' count (a "
        "greedy test episode every 10 training episodes; solved at 10 tests in a "
        "row that reach the treasure; the episodes before the first of them). Sizes "
        "are bsuite's: the authors' grid of size N has N - 1 steps, so each row "
        "here is one step deeper than the authors' row of the same N.",
        "",
        *protocol_table(cells, ctl),
        "",
        f"- {verdict.statement()} Rule, stated before the runs: {verdict.rule}.",
        "",
        "### What carries its deep exploration: the one-factor ablation",
        "",
        "From the protocol, one factor at a time set to su's library default, 10 "
        "seeds at each size (the authors' count; unsolved seeds at the budget + 1 "
        "in the median and in P). The expectation, stated before the runs "
        f"(`experiments/deepsea/authors.py`): deep exploration depends on "
        f"{' and '.join(authors.EXPECTED_CARRIERS)}.",
        "",
        *ablation_table(cells),
        "",
        *ablation_reading(cells),
        "",
        "### A network psi that keeps what the table gives",
        "",
        "Written from the ablation's N = 20 row and before their runs "
        "(`PSI_DESIGNS` in `experiments/deepsea/authors.py`, with the property of "
        "the table each keeps and what we expected): psi = 1 + f(obs), `one_plus` "
        "with f an MLP whose output layer starts at zero (the table's start, psi = 1 "
        "at every pair), `local` with f = W tanh(E[s]), E's per-cell rows starting "
        "at zero (the start, and a state never visited keeps psi = 1 exactly). The "
        "rest is the protocol; `-`: not run (the MLP runs at the ablation's sizes).",
        "",
        *psi_table(cells),
        "",
        "### Stochastic DeepSea",
        "",
        *stochastic_lines(root, cells, noisy),
        "",
        "### Cost",
        "",
        *cost_lines(cells, ctl),
    ]
