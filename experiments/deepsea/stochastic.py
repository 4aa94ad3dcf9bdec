"""Stochastic DeepSea (bsuite's ``deep_sea_stochastic``): the stochastic figure's
cells beside the control figure's deterministic ones, and the report's section.

The rule, stated in the report: an episode is bad when the agent took "left" in a
cell on the diagonal (row = column), the cells from which the treasure can still be
reached (bsuite's ``bad_episode`` flag, which its analysis counts); a seed learns at
the first episode at which fewer than 90% of its episodes so far were bad, as on the
deterministic env. A right move that fails drops the agent off the diagonal without
making the episode bad, so the rule judges the agent's choices, not the env's luck.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from experiments.command import folder, records
from experiments.command.report import FINAL_WINDOW
from experiments.deepsea.measures import (
    cap_step,
    half_solved,
    read_cell,
    solved_and_median,
)
from experiments.deepsea.settings import (
    STOCHASTIC_AGENTS,
    STOCHASTIC_EPISODES,
    STOCHASTIC_SIZES,
)
from experiments.figures.parts import seed_folders
from ipblr_jax.harness.history import BAD_FRACTION

Found = Mapping[tuple[str, int], dict]


def best_treasure_rate(size: int) -> float:
    """The probability that always moving right reaches the treasure: each of the
    ``N - 1`` right moves it takes succeeds with probability ``1 - 1/N``."""
    return (1 - 1 / size) ** (size - 1)


def random_bad_fraction(size: int, stochastic: bool = True) -> float:
    """The probability that an episode of the uniformly random policy is bad.

    On the diagonal at a row before the last, "left" (1/2) makes the episode bad, a
    right move that succeeds (``a = (1 - 1/N) / 2``) keeps the agent there, and one
    that fails (``b = 1 / (2N)``) leaves it off the diagonal for good; in the last
    row "right" (1/2) ends the episode well. So ``1 - P(bad) = sum_{r < N-1} a^r b
    + a^(N-1) / 2``; on the deterministic env (``b = 0``) that is ``2^-N``.
    """
    fail = 1 / size if stochastic else 0.0
    stay, leave = (1 - fail) / 2, fail / 2
    good = sum(stay**row * leave for row in range(size - 1)) + stay ** (size - 1) / 2
    return 1 - good


def stochastic(root: Path) -> dict[tuple[str, int], dict]:
    """``{(agent, size): read_cell(...)}`` of the stochastic figure's finished
    cells, each with ``treasure``: per seed, the fraction of its last
    ``FINAL_WINDOW`` episodes that reached the treasure (the denoised return)."""
    out = {}
    for size in STOCHASTIC_SIZES:
        for agent in STOCHASTIC_AGENTS:
            path = root / "stochastic" / f"N{size}-{agent}"
            cell = read_cell(path)
            if cell is None:
                continue
            out[(agent, size)] = {**cell, "treasure": final_treasure(path)}
    return out


def final_treasure(path: Path) -> list[float]:
    """Per seed of the finished cell at ``path`` (its folder or its parts): the
    fraction of its last ``FINAL_WINDOW`` episodes that reached the treasure."""
    treasure = []
    for part in seed_folders(path):
        summary = records.read_json(part / folder.SUMMARY)
        treasure += summary["points"][0]["per_seed"]["final_treasure"]
    return treasure


def stochastic_section(found: Found, ctl: Found) -> list[str]:
    """The report's section: the rule, the table beside the deterministic cells,
    and what the noise precision does."""
    chance = ", ".join(
        f"{random_bad_fraction(n):.3f} at N = {n}" for n in STOCHASTIC_SIZES
    )
    near = [n for n in STOCHASTIC_SIZES if random_bad_fraction(n) < 0.95]
    near_text = (
        f", so at N = {_sizes(near)} the rule asks for little more than chance"
        if near
        else ""
    )
    lines = [
        "## Stochastic DeepSea",
        "",
        "bsuite's deep_sea_stochastic (`stochastic=true`): a right move fails with "
        "probability 1/N, leaving the column as it was, and the reward in the first "
        "and last column of the last row carries N(0, 1) noise, so the best expected "
        "treasure rate is (1 - 1/N)^(N - 1), about 0.37. `python -m experiments."
        f"deepsea stochastic` runs {', '.join(STOCHASTIC_AGENTS)} at N = "
        f"{', '.join(map(str, STOCHASTIC_SIZES))}, with the mapping per seed and each "
        "agent's tuned values from the deterministic N = 10, not retuned, for a fixed "
        f"{STOCHASTIC_EPISODES:,} episodes with no early stop (the deterministic "
        "protocol's stop ends a run as soon as every seed has learnt, which here "
        "happens at chance, below; 2,000 episodes is what the CPU allows bootdqn).",
        "",
        "**The rule.** The return is noisy, so an episode is judged by bsuite's "
        'flag, not by its return: it is bad when the agent took "left" in a cell '
        "on the diagonal (row = column), the cells from which the treasure can still "
        "be reached. A right move that fails drops the agent off the diagonal "
        "without making the episode bad, so the rule judges the agent's choices, "
        "not the env's luck. A seed learns at the first episode at which fewer than "
        f"{BAD_FRACTION:.0%} of its episodes so far were bad, as on the "
        "deterministic env. The uniformly "
        f"random policy's bad fraction is {chance} (on the deterministic env "
        f"1 - 2^-N){near_text}, and a seed whose first episode is not bad has "
        "learnt at episode 1. The treasure rate (each episode's denoised return: "
        "whether it reached the treasure, without the noise) is over each seed's "
        f"last {FINAL_WINDOW} episodes, and tells an agent that goes for the "
        "treasure from one that does not.",
        "",
        "| N | agent | seeds | solved | median learning time | deterministic, "
        "within as many episodes: solved, median | treasure rate, last episodes "
        "(median over seeds) | best possible |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for size in STOCHASTIC_SIZES:
        for agent in STOCHASTIC_AGENTS:
            cell = found.get((agent, size))
            if cell is None:
                lines.append(f"| {size} | {agent} | not run yet ||||||")
                continue
            solved, median = solved_and_median(cell)
            other = ctl.get((agent, size))
            if other is None:
                beside = "not in the control figure"
            else:
                beside = ", ".join(solved_and_median(within(other, cell["budget"])))
            rate = float(np.median(cell["treasure"]))
            lines.append(
                f"| {size} | {agent} | {len(cell['times'])} | {solved} | {median} | "
                f"{beside} | {rate:.2f} | {best_treasure_rate(size):.2f} |"
            )
    more = [*reach_lines(found, ctl), *beta_lines(found, ctl)]
    return lines + ([""] + more if more else [])


def within(cell: Mapping, budget: int) -> dict:
    """``cell`` as if its budget were ``budget`` episodes: a seed that learnt later
    is unsolved (the deterministic cells ran 10,000)."""
    times = [t if t is not None and t <= budget else None for t in cell["times"]]
    return {**cell, "times": times, "budget": budget}


def reach(found: Found, ctl: Found, agent: str) -> tuple[list, list, list]:
    """``agent``'s stochastic sizes run, those it solves on at least half its seeds,
    and those its deterministic cell solves so within as many episodes."""
    ran = [size for size in STOCHASTIC_SIZES if (agent, size) in found]
    noisy = [s for s in ran if half_solved(found[(agent, s)])]
    plain = [
        s
        for s in ran
        if (agent, s) in ctl
        and half_solved(within(ctl[(agent, s)], found[(agent, s)]["budget"]))
    ]
    return ran, noisy, plain


def reach_lines(found: Found, ctl: Found) -> list[str]:
    """Per agent, the sizes it solves on at least half its seeds, stochastic and
    deterministic."""
    lines = []
    for agent in STOCHASTIC_AGENTS:
        ran, noisy, plain = reach(found, ctl, agent)
        if not ran:
            continue
        lines.append(
            f"- {agent} meets bsuite's rule on at least half its seeds at N = "
            f"{_sizes(noisy)} of the stochastic env's {_sizes(ran)}; the "
            f"deterministic env, within as many episodes, at {_sizes(plain)}."
        )
    return lines


def summary_line(found: Found, ctl: Found) -> list[str]:
    """One line for the report's summary: each agent's median treasure rate per
    size against the best possible, and its sizes solved by bsuite's rule beside the
    deterministic env's within as many episodes (nothing before a cell has
    finished)."""
    parts = []
    for agent in STOCHASTIC_AGENTS:
        ran, noisy, plain = reach(found, ctl, agent)
        if not ran:
            continue
        rates = ", ".join(
            f"{np.median(found[(agent, s)]['treasure']):.2f}" for s in ran
        )
        parts.append(
            f"{agent} {rates} (bsuite's rule met at N = {_sizes(noisy)}; "
            f"deterministic: {_sizes(plain)})"
        )
    if not parts:
        return []
    best = ", ".join(f"{best_treasure_rate(s):.2f}" for s in STOCHASTIC_SIZES)
    return [
        f"- Stochastic DeepSea (N = {_sizes(STOCHASTIC_SIZES)}, "
        f"{STOCHASTIC_EPISODES:,} episodes): the median treasure rate over the last "
        f"{FINAL_WINDOW} episodes is {'; '.join(parts)}, against a best of {best} "
        f"at N = {_sizes(STOCHASTIC_SIZES)}."
    ]


def beta_lines(found: Found, ctl: Found) -> list[str]:
    """What the noise precision fitted by the evidence does: for each agent with a
    fitted beta, its median final beta on both envs and whether the median reached
    the cap (beta_max), and when."""
    lines = []
    for agent in STOCHASTIC_AGENTS:
        for size in STOCHASTIC_SIZES:
            cell, other = found.get((agent, size)), ctl.get((agent, size))
            if cell is None or "beta" not in cell["diagnostics"]:
                continue
            text = f"{cell['diagnostics']['beta']:.3g} ({_cap(cell)})"
            if other is not None and "beta" in other["diagnostics"]:
                text += (
                    f" against {other['diagnostics']['beta']:.3g} on the "
                    f"deterministic env ({_cap(other)})"
                )
            lines.append(
                f"- {agent}'s noise precision beta at N = {size}, the median over "
                f"seeds at the last refit: {text}."
            )
    return lines


def _cap(cell: Mapping) -> str:
    step = cap_step(cell)
    if cell["beta_max"] is None:
        return "no cap"
    if step is None:
        return f"the median never at the cap {cell['beta_max']:g}"
    return f"the median at the cap {cell['beta_max']:g} from env step {step}"


def _sizes(sizes) -> str:
    return ", ".join(map(str, sizes)) if sizes else "none"
