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
    SIZES,
)

Found = Mapping[tuple[str, int], dict]


def control(root: Path) -> dict[tuple[str, int], dict]:
    """``{(agent, size): read_cell(...)}`` of the control figure's finished cells."""
    wanted = [(CONTROL, size) for size in SIZES]
    for size in CONTROL_PAIR_SIZES:
        for agent in CONTROL_PAIRED:
            wanted.append((agent, size))
    out = {}
    for agent, size in wanted:
        found = read_cell(root / "control" / f"N{size}-{agent}")
        if found is not None:
            out[(agent, size)] = found
    return out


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
    order = (CONTROL, *CONTROL_PAIRED)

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
        "it at every size, and dqn and ipblr at N = "
        f"{', '.join(map(str, CONTROL_PAIR_SIZES))}, all with bsuite's action mapping "
        "drawn per seed (`mapping=seed`) rather than gymnax's one shared mapping of "
        "the figures above, each with its tuned values from N = 10 (bootdqn's tuning "
        "ran with the mapping per seed).",
        "",
        *control_table(ctl),
    ]
