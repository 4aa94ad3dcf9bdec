"""The reproduction report's tables: measures, comparisons, tuning, wall times."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.command import folder, records
from experiments.command.report import interval
from experiments.figures.parts import seed_folders
from experiments.figures.suite import PAPER_AGENTS
from experiments.paper import measures, settings
from experiments.paper.series import Data, Series, key
from experiments.paper.verdicts import NOT_IN_PAPER


def text_lines(text: str) -> list[str]:
    """A block of the report's text as its lines; a last newline ends the block with
    an empty line."""
    return text.split("\n")


def interval_text(values: np.ndarray) -> str:
    iv = interval(values, reps=measures.REPS)
    if iv["mean"] is None:
        return "n/a"
    mean_low, mean_high = iv["ci95"]
    iqm_low, iqm_high = iv["iqm_ci95"]
    return (
        f"{iv['mean']:.1f} [{mean_low:.1f}, {mean_high:.1f}] | "
        f"{iv['iqm']:.1f} [{iqm_low:.1f}, {iqm_high:.1f}]"
    )


def measures_table(
    data: Mapping[str, Data], series: Sequence[Series], measures
) -> list[str]:
    """Mean [95% CI] | IQM [95% CI] of each measure, one row per series."""
    columns = " | ".join(f"{m} mean [CI] | IQM [CI]" for m in measures)
    lines = [f"| env | series | n | {columns}", "|" + "---|" * (3 + 2 * len(measures))]
    notes = []  # the series with a diverged seed
    for s in series:
        d = data.get(key(s))
        if d is None:
            missing = f"missing: `{s.figure}/{s.cell}` not finished"
            lines.append(f"| {s.env} | {s.name} | {missing} |")
            continue
        cells = " | ".join(interval_text(d.measure(m)) for m in measures)
        lines.append(f"| {s.env} | {s.name} | {d.seeds} | {cells} |")
        diverged = d.diverged_step[d.diverged_step >= 0]
        if diverged.size:
            notes.append(
                f"{s.env}/{s.name}: {diverged.size} of {d.seeds} seeds "
                f"(first at env step {int(diverged.min()):,})"
            )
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


def wall_times(root: Path) -> list[str]:
    """Per cell, the wall time (compile + run) of its finished folders: summed over
    its runs, and its longest run's, since the runs of a cell in parts may have run
    side by side."""
    lines = [
        "| figure | cell | seeds | runs | wall time (compile + run, summed over its "
        "runs) | longest run |",
        "|---|---|---|---|---|---|",
    ]
    for figure in settings.ALL_FIGURES:
        for cell in settings.cells(figure):
            done = seed_folders(cell.out(root))
            if not done:
                lines.append(f"| {figure} | {cell.name} | not finished | | | |")
                continue
            summaries = [records.read_json(p / folder.SUMMARY) for p in done]
            configs = [records.read_json(p / folder.CONFIG) for p in done]
            seeds = sum(c["runs"][0]["seeds"] for c in configs)
            minutes = [folder.wall_seconds(s) / 60 for s in summaries]
            lines.append(
                f"| {figure} | {cell.name} | {seeds} | {len(done)} | "
                f"{sum(minutes):.0f} min | {max(minutes):.0f} min |"
            )
    return lines


def tuning_points(summary: Mapping, agent: str) -> str:
    """Each tuning point's label and mean final_return: ``sigma=1: 645.7; ...``."""
    texts = []
    for point in summary["points"]:
        label = point["label"].removeprefix(agent).strip() or "-"
        texts.append(f"{label}: {point['final_return']['mean']:.1f}")
    return "; ".join(texts)


def values_text(values: Mapping[str, float]) -> str:
    """``sigma=1, beta=100``."""
    return ", ".join(f"{k}={v:g}" for k, v in values.items())


def tuning_table(root: Path) -> list[str]:
    lines = [
        "| env | agent | configurations (final_return mean over 3 tuning seeds) "
        "| chosen |",
        "|---|---|---|---|",
    ]
    for env in settings.ENVS:
        for agent in PAPER_AGENTS:
            out = root / "tuning" / f"{env}-{agent}"
            try:
                summary = records.read_json(out / folder.SUMMARY)
                chosen = settings.tuned(root, env, agent)
            except (OSError, ValueError):
                lines.append(f"| {env} | {agent} | not run | |")
                continue
            points = tuning_points(summary, agent)
            lines.append(f"| {env} | {agent} | {points} | {values_text(chosen)} |")
    return lines


def aggregate_table(data: Mapping[str, Data], fig2, norm) -> list[str]:
    """Each Figure 2 series' normalised final_return over the envs, mean and IQM."""
    agg_lines = []
    for name in dict.fromkeys(s.name for s in fig2):
        scores = {
            e: data[f"{e}/{name}"].measure("final_return")
            for e in norm
            if f"{e}/{name}" in data
        }
        if len(scores) == len(settings.ENVS):
            a = measures.normalised_aggregate(scores, norm)
            mean_low, mean_high = a["mean_ci"]
            iqm_low, iqm_high = a["iqm_ci"]
            agg_lines.append(
                f"| {name} | {a['mean']:.3f} [{mean_low:.3f}, {mean_high:.3f}] | "
                f"{a['iqm']:.3f} [{iqm_low:.3f}, {iqm_high:.3f}] |"
            )
    if not agg_lines:
        return []
    return [
        "Normalised final_return over the three envs (stratified over envs):",
        "",
        "| series | mean [95% CI] | IQM [95% CI] |",
        "|---|---|---|",
        *agg_lines,
        "",
    ]


def paper_and_dqn_tables(rows: Sequence[Mapping]) -> list[str]:
    """The comparisons with the paper's baselines, then dqn's in a table of its own."""
    dqn = [r for r in rows if r["y"].endswith(f"/{NOT_IN_PAPER}")]
    lines = [*comparison_table([r for r in rows if r not in dqn]), ""]
    if dqn:
        lines += [
            f"ipblr against {NOT_IN_PAPER}, which the paper did not run (it changes no "
            "verdict):",
            "",
            *comparison_table(dqn),
            "",
        ]
    return lines
