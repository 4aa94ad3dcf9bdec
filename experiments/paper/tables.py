"""The reproduction report's tables: measures, comparisons, tuning, wall times."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments import folder, records
from experiments.paper import measures, settings
from experiments.paper.series import Data, Series, key
from experiments.paper.verdicts import NOT_IN_PAPER
from experiments.parts import seed_folders
from experiments.report import interval
from experiments.suite import EXTENSION, PAPER_AGENTS


def interval_text(values: np.ndarray) -> str:
    iv = interval(values, reps=measures.REPS)
    if iv["mean"] is None:
        return "n/a"
    return (
        f"{iv['mean']:.1f} [{iv['ci95'][0]:.1f}, {iv['ci95'][1]:.1f}] | "
        f"{iv['iqm']:.1f} [{iv['iqm_ci95'][0]:.1f}, {iv['iqm_ci95'][1]:.1f}]"
    )


def measures_table(
    data: Mapping[str, Data], series: Sequence[Series], measures
) -> list[str]:
    """Mean [95% CI] | IQM [95% CI] of each measure, one row per series."""
    head = "| env | series | n | " + " | ".join(
        f"{m} mean [CI] | IQM [CI]" for m in measures
    )
    lines = [head, "|" + "---|" * (3 + 2 * len(measures))]
    for s in series:
        d = data.get(key(s))
        if d is None:
            lines.append(
                f"| {s.env} | {s.name} | missing: `{s.figure}/{s.cell}` not finished |"
            )
            continue
        cells = " | ".join(interval_text(d.measure(m)) for m in measures)
        lines.append(f"| {s.env} | {s.name} | {d.seeds} | {cells} |")
    notes = [
        f"{s.env}/{s.name}: {int((d.diverged_step >= 0).sum())} of {d.seeds} seeds "
        f"(first at env step {int(d.diverged_step[d.diverged_step >= 0].min()):,})"
        for s in series
        if (d := data.get(key(s))) is not None and (d.diverged_step >= 0).any()
    ]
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
    lines = [
        "| figure | cells finished | wall time (compile + run, this machine) | "
        "extra-seed cells finished (`extend=true`) | their wall time |",
        "|---|---|---|---|---|",
    ]

    def minutes(cells):  # each cell's finished folders (its parts, if run in parts)
        return (
            sum(
                folder.wall_seconds(records.read_json(o / folder.SUMMARY))
                for parts in cells
                for o in parts
            )
            / 60
        )

    for figure in settings.ALL_FIGURES:
        cells = []
        for env in settings.ENVS:  # the envs whose tuning is there
            try:
                cells += settings.cells(figure, root, [env])
            except ValueError:
                continue
        outs = [c.out(root) for c in cells]
        done = [seed_folders(o) for o in outs]
        done = [parts for parts in done if parts]
        more = [seed_folders(o.with_name(o.name + EXTENSION)) for o in outs]
        more = [parts for parts in more if parts]
        lines.append(
            f"| {figure} | {len(done)} / {len(cells)} | {minutes(done):.0f} min | "
            f"{len(more)} | {minutes(more):.0f} min |"
        )
    return lines


def tuning_table(root: Path) -> list[str]:
    lines = [
        "| env | agent | configurations (final_return mean over 3 tuning seeds) | chosen |",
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
            points = "; ".join(
                f"{p['label'].removeprefix(agent).strip() or '-'}: {p['final_return']['mean']:.1f}"
                for p in summary["points"]
            )
            text = ", ".join(f"{k}={v:g}" for k, v in chosen.items())
            lines.append(f"| {env} | {agent} | {points} | {text} |")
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
            agg_lines.append(
                f"| {name} | {a['mean']:.3f} [{a['mean_ci'][0]:.3f}, {a['mean_ci'][1]:.3f}] | "
                f"{a['iqm']:.3f} [{a['iqm_ci'][0]:.3f}, {a['iqm_ci'][1]:.3f}] |"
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
