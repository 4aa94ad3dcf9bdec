"""The positive control: bootdqn (Bootstrapped DQN with randomized prior functions)
on DeepSea with bsuite's action mapping per seed, read against the paper agents on
the same envs, and what it says about the harness."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

from experiments.deepsea.measures import (
    half_solved,
    reach,
    reach_text,
    read_cell,
    scored,
    solved_and_median,
    sooner,
    sooner_columns,
)
from experiments.deepsea.settings import (
    AGENTS,
    CONTROL,
    CONTROL_PAIR_SIZES,
    CONTROL_PAIRED,
    DEEP_AGENTS,
    DEEP_MORE_SIZES,
    OPTION_CELLS,
    SIZES,
)
from experiments.figures.verdict import Verdict

Found = Mapping[tuple[str, int], dict]


def control(root: Path) -> dict[tuple[str, int], dict]:
    """``{(agent, size): read_cell(...)}`` of the control figure's finished cells; a
    :data:`OPTION_CELLS` cell under its name less the size (``su-posterior``)."""
    wanted = [
        (agent, size)
        for agent in (CONTROL, *DEEP_AGENTS)
        for size in (*SIZES, *DEEP_MORE_SIZES.get(agent, ()))
    ]
    for size in CONTROL_PAIR_SIZES:
        for agent in CONTROL_PAIRED:
            wanted.append((agent, size))
    wanted += [option_key(name) for name in OPTION_CELLS]
    out = {}
    for agent, size in wanted:
        found = read_cell(root / "control" / f"N{size}-{agent}")
        if found is not None:
            out[(agent, size)] = found
    return out


def option_key(name: str) -> tuple[str, int]:
    """An :data:`OPTION_CELLS` cell's key in :func:`control`: ``(name less "N<size>-",
    size)``."""
    _, size, _ = OPTION_CELLS[name]
    return name.removeprefix(f"N{size}-"), size


def growth(ctl: Found, agent: str = CONTROL) -> dict | None:
    """How the median learning time grows with N over the sizes at which at least
    half the agent's seeds solved (so the median is a learning time, not the
    budget): least-squares fits of ``log T = a + b log N`` (a polynomial, ``N^b``)
    and of ``log T = c + d N`` (an exponential, ``e^d`` per unit of N), with each
    fit's residual sum of squares in log T. None with fewer than 3 such sizes."""
    sizes = sorted(
        size for (a, size), cell in ctl.items() if a == agent and half_solved(cell)
    )
    if len(sizes) < 3:
        return None
    n = np.array(sizes, float)
    log_t = np.log([np.median(scored(ctl[(agent, s)])) for s in sizes])
    out = {"sizes": sizes}
    for name, x in (("polynomial", np.log(n)), ("exponential", n)):
        design = np.stack([np.ones_like(x), x], 1)
        coef, *_ = np.linalg.lstsq(design, log_t, rcond=None)
        rss = np.sum((design @ coef - log_t) ** 2)
        out[name] = {"slope": float(coef[1]), "rss": float(rss)}
    return out


def control_table(ctl: Found) -> list[str]:
    """Every control cell: seeds, solved, median learning time, 2^N."""
    lines = [
        "| agent | N | seeds | solved | median learning time (episodes) | 2^N "
        "| wall time |",
        "|---|---|---|---|---|---|---|",
    ]
    order = (
        CONTROL,
        *DEEP_AGENTS,
        *CONTROL_PAIRED,
        *(option_key(name)[0] for name in OPTION_CELLS),
    )

    def agent_then_size(item):
        (agent, size), _ = item
        return order.index(agent), size

    for (agent, size), cell in sorted(ctl.items(), key=agent_then_size):
        solved, text = solved_and_median(cell)
        lines.append(
            f"| {agent} | {size} | {len(cell['times'])} | {solved} | {text} | "
            f"{2**size:.3g} | {cell['wall_s'] / 60:.0f} min |"
        )
    return lines


def paired_rows(ctl: Found) -> list[dict]:
    """P(bootdqn learns sooner than each paired agent) at each paired size, on the
    same envs (the mapping per seed)."""
    rows = []
    for size in CONTROL_PAIR_SIZES:
        for agent in CONTROL_PAIRED:
            if (CONTROL, size) in ctl and (agent, size) in ctl:
                comparison = sooner(ctl[(CONTROL, size)], ctl[(agent, size)])
                rows.append({"agent": agent, "size": size, **comparison})
    return rows


def control_lines(ctl: Found, found: Found) -> list[str]:
    """The control's verdict: whether the harness can be passed, and how bootdqn's
    learning time grows. ``found``: the sizes figure's cells (the shared mapping)."""
    if not any(a == CONTROL for a, _ in ctl):
        return ["", "- The positive control (bootdqn) has not run yet."]
    rows = paired_rows(ctl)
    lines = [""]
    if rows:
        lines += [
            "bootdqn against the paper agents on the same envs (the mapping per seed), "
            "learning time:",
            "",
            "| N | against | P(bootdqn learns sooner) [95% CI] | outcome |",
            "|---|---|---|---|",
            *[f"| {r['size']} | {r['agent']} | {sooner_columns(r)}" for r in rows],
            "",
        ]
    return lines + control_verdict(ctl, found)


def control_verdict(ctl: Found, found: Found) -> list[str]:
    """Whether the harness can be passed, and how bootdqn's learning time grows (the
    report's summary and verdict)."""
    if not any(a == CONTROL for a, _ in ctl):
        return ["- The positive control (bootdqn) has not run yet."]
    lines = []
    own = reach(ctl, CONTROL)
    paired = {k: v for k, v in ctl.items() if k[0] != CONTROL}
    others = []  # each paper agent's reach, in the sizes figure and in the control's
    for cells in (found, paired):
        for agent in AGENTS:
            r = reach(cells, agent)
            if r is not None:
                others.append(r)
    best_other = max(others) if others else None
    ran = ", ".join(map(str, sorted(s for a, s in ctl if a == CONTROL)))
    if own is None:
        own_text = "no size is solved by at least half its seeds"
    else:
        own_text = f"the largest size it solves on at least half its seeds is N = {own}"
    other_text = "none" if best_other is None else f"N = {best_other}"
    lines.append(
        f"- **The positive control, bootdqn (run at N = {ran}): {own_text}; "
        f"of any paper agent, {other_text}.**"
    )
    if own is not None and (best_other is None or own > best_other):
        lines.append(
            "  The harness can be passed: an agent known to explore deeply solves, "
            "through the same code, env and protocol, sizes that no paper agent "
            "solves, so their failure there is theirs, not the harness's."
        )
    else:
        lines.append(
            "  bootdqn solves no size beyond the paper agents', so this harness has "
            "not been shown passable: its failures cannot yet be read as the agents'."
        )
    fit = growth(ctl)
    if fit is None:
        lines.append(
            "  Its growth with N is not fitted: fewer than 3 sizes solved by at least "
            "half its seeds."
        )
    else:
        poly, expo = fit["polynomial"], fit["exponential"]
        sizes = ", ".join(map(str, fit["sizes"]))
        lines.append(
            f"  Its median learning time over N = {sizes} "
            f"grows like N^{poly['slope']:.2f} (residual {poly['rss']:.3f} in log T) "
            f"or {np.exp(expo['slope']):.3f}^N (residual {expo['rss']:.3f}); "
            "dithering exploration needs about 2^N."
        )
    return lines


GOAL_RULE = (
    "at every size that bootdqn solves on at least half its seeds, the agent solves "
    "on at least half its seeds too, with a median learning time (unsolved seeds at "
    "the budget + 1) at most twice bootdqn's"
)


def deep_goal(ctl: Found, agent: str) -> Verdict:
    """Whether ``agent`` meets the goal stated before its runs (:data:`GOAL_RULE`)
    against the control, over the sizes both have finished."""
    rows = []
    for size in SIZES:
        control_cell, cell = ctl.get((CONTROL, size)), ctl.get((agent, size))
        if control_cell is None or cell is None or not half_solved(control_cell):
            continue
        ratio = float(np.median(scored(cell)) / np.median(scored(control_cell)))
        met = half_solved(cell) and ratio <= 2
        rows.append(
            {"size": size, "ratio": ratio, "met": met, "half": half_solved(cell)}
        )
    claim = f"{agent} explores as deeply as the control"
    if not rows:
        return Verdict(claim, GOAL_RULE, (), "pending", "no size of both has finished")
    missed = [r for r in rows if not r["met"]]
    sizes = ", ".join(str(r["size"]) for r in rows)
    if not missed:
        outcome, reason = "holds", f"met at every size both ran: N = {sizes}"
    else:
        first = missed[0]
        why = (
            "solved on fewer than half its seeds"
            if not first["half"]
            else f"median learning time {first['ratio']:.2f}x bootdqn's"
        )
        met = [str(r["size"]) for r in rows if r["met"]]
        outcome = "partly" if met else "does not hold"
        where = f"met at N = {', '.join(met)}" if met else "met at no size"
        reason = f"{where}; first missed at N = {first['size']}: {why}"
    return Verdict(claim, GOAL_RULE, tuple(rows), outcome, reason)


def deep_agent_lines(ctl: Found) -> list[str]:
    """Each DEEP_AGENTS agent against the control: its goal's verdict, its reach, its
    wall time beside bootdqn's, and its OPTION_CELLS comparisons."""
    lines = []
    for agent in DEEP_AGENTS:
        if not any(a == agent for a, _ in ctl):
            lines.append(f"- {agent} has not run yet.")
            continue
        verdict = deep_goal(ctl, agent)
        lines.append(
            f"- {verdict.statement()} Rule, stated before its runs: {verdict.rule}."
        )
        lines.append(f"  Its reach: {reach_text(ctl, agent)}.")
        walls = [
            (size, ctl[(agent, size)]["wall_s"], ctl[(CONTROL, size)]["wall_s"])
            for size in SIZES
            if (agent, size) in ctl and (CONTROL, size) in ctl
        ]
        if walls:
            text = ", ".join(
                f"N = {size}: {own / 60:.0f} min against {other / 60:.0f}"
                for size, own, other in walls
            )
            lines.append(f"  Its wall time beside bootdqn's (same seeds): {text}.")
        for size in DEEP_MORE_SIZES.get(agent, ()):
            if (agent, size) in ctl:
                cell = ctl[(agent, size)]
                solved, median = solved_and_median(cell)
                lines.append(
                    f"  Past bsuite's sizes, at N = {size}: {solved} seeds solved, "
                    f"median learning time {median} episodes, "
                    f"{cell['wall_s'] / 60:.0f} min."
                )
    for name, (agent, size, values) in OPTION_CELLS.items():
        key = option_key(name)
        if key in ctl and (agent, size) in ctl:
            row = sooner(ctl[key], ctl[(agent, size)])
            words = " ".join(f"{k}={v}" for k, v in values.items())
            low, high = row["ci"]
            lines.append(
                f"- {agent} with {words} against its default at N = {size}: "
                f"P(learns sooner) = {row['poi']:.2f} [{low:.2f}, {high:.2f}], "
                f"{row['outcome']}."
            )
    return lines


def control_section(ctl: Found) -> list[str]:
    """The report's section on the control, up to the verdict."""
    return [
        "## The positive control: bootdqn, with the mapping per seed",
        "",
        "Bootstrapped DQN with randomized prior functions (Osband, Aslanides and "
        "Cassirer, 2018) is bsuite's reference agent for deep_sea: K = 20 members, "
        "each a trainable MLP plus a frozen random prior MLP scaled by prior_scale, "
        "acting greedily on one member drawn per episode (bsuite's network, replay "
        "and schedule; docs/command.md). `python -m experiments.deepsea control` runs "
        "it at every size, with Successor Uncertainties (su: a Bayesian linear "
        "regression on the reward, carried to Q by successor features; Janz et al., "
        "2019), and dqn and ipblr at N = "
        f"{', '.join(map(str, CONTROL_PAIR_SIZES))}, all with bsuite's action mapping "
        "drawn per seed (`mapping=seed`) rather than gymnax's one shared mapping of "
        "the figures above, each with its tuned values from N = 10 (bootdqn's tuning "
        "ran with the mapping per seed).",
        "",
        *control_table(ctl),
        "",
        *AUTHORS_PROTOCOL,
    ]


# The OPTION_CELLS that change su's update schedule, each with its Adam steps a step
# and an episode (a DeepSea episode is N steps).
SCHEDULE_CELLS = "; ".join(
    f"{option_key(name)[0]} at N = {size}: {values['sgd_steps']} a step, "
    f"{values['sgd_steps'] * size} an episode"
    for name, (_, size, values) in OPTION_CELLS.items()
    if "sgd_steps" in values
)
# su's protocol beside its authors' DeepSea runs (their paper's Figure 3, and
# specs/deepsea_su.json with config.py's defaults in successor_uncertainties_tabular).
AUTHORS_PROTOCOL = [
    "su's protocol against its authors' DeepSea runs (their Figure 3):",
    "",
    "| | here | the authors |",
    "|---|---|---|",
    f"| sizes | {', '.join(map(str, (*SIZES, *DEEP_MORE_SIZES['su'])))} "
    "| 20, 40, 60, 80, 100 |",
    "| features, networks | 20; phi and psi each obs -> 20 (ReLU) -> A x 20 "
    "| 20; phi the same, psi linear in the one-hot state (a table, `use_network` "
    "off) |",
    "| updates | one Adam step (batch 100, lr 1e-3) per env step (the cells "
    f"{SCHEDULE_CELLS}) | 40 Adam steps (batch 100, lr 1e-3) at each episode's end |",
    "| replay | 10,000 | 10,000 |",
    "| discount | 0.99 | 1 |",
    "| reward | bsuite's: 1 at the treasure, 0.01 / N per right move | 1 at the "
    "treasure, 1 / (100 (N - 1)) per right move |",
    "| action mapping | bsuite's, drawn per seed | drawn per state at random |",
    "| solved | bsuite's: under 90% bad episodes so far | 10 greedy tests in a row "
    "(one every 10 episodes) summing above 9.8 |",
    "| budget | 10,000 episodes | 60,000 episodes |",
    "",
    "The measures differ: the authors count greedy test episodes on the mean, "
    "bsuite counts every training episode, so the two learning times are not the "
    "same number.",
]
