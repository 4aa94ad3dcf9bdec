"""The reproduction's verdicts: each claim of Section 6 from its comparisons.

Unless a claim says otherwise: **holds** when every comparison of the claim is
*better*, **does not hold** when none is, else **partly**; **pending** while a run it
needs is not finished.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments.paper import measures, settings
from experiments.paper.measures import comparisons
from experiments.paper.series import key, load_all
from experiments.report import interval


def pair_verdict(outcomes: Sequence[str]) -> str:
    """holds: every comparison better; does not hold: none better; else partly."""
    if not outcomes:
        return "pending"
    better = sum(o == "better" for o in outcomes)
    if better == len(outcomes):
        return "holds"
    return "does not hold" if better == 0 else "partly"


def _combine(*verdicts: str) -> str:
    if "pending" in verdicts:
        return "pending"
    if all(v == "holds" for v in verdicts):
        return "holds"
    if all(v == "does not hold" for v in verdicts):
        return "does not hold"
    return "partly"


def claim_a(data, fig2, seeds=None):
    baselines = [
        n for n in ("bdqn paper", "bdqn tuned", "bdqn reference", "noisynet", "dqn")
    ]
    pairs = [(f"{e}/ipblr", f"{e}/{b}") for e in settings.ENVS for b in baselines]
    rows = comparisons(data, pairs, "final_return", seeds)
    verdict = pair_verdict([r["outcome"] for r in rows])
    if len(rows) < len(pairs):  # a missing pair could still turn it
        verdict = "pending"
    return rows, verdict


def claim_b(data, fig2, seeds=None):
    baselines = ("bdqn paper", "bdqn tuned", "bdqn reference", "noisynet", "dqn")
    pairs = [(f"{e}/ipblr", f"{e}/{b}") for e in settings.ENVS for b in baselines]
    jump = comparisons(data, pairs, "jumpstart", seeds)
    degr = comparisons(data, pairs, "degradation", seeds)
    verdicts = []
    for rows in (jump, degr):
        v = pair_verdict([r["outcome"] for r in rows])
        verdicts.append("pending" if len(rows) < len(pairs) else v)
    return jump + degr, _combine(*verdicts), verdicts


def claim_c(data, fig2, seeds=None):
    forms = ("bdqn paper", "bdqn tuned", "bdqn reference")
    pairs = [(f"{e}/{f}", f"{e}/noisynet") for f in forms for e in settings.ENVS]
    rows = comparisons(data, pairs, "final_return", seeds)
    tuned = [r["outcome"] for r in rows if r["x"].endswith("/bdqn tuned")]
    if len(tuned) < len(settings.ENVS):
        return rows, "pending"
    better, worse = tuned.count("better"), tuned.count("worse")
    verdict = (
        "holds"
        if better >= 2 and worse == 0
        else "does not hold"
        if better == 0
        else "partly"
    )
    return rows, verdict


def claim_d(data, fig4a, seeds=None):
    adaptive = "CartPole/ipblr adaptive beta"
    fixed = [key(s) for s in fig4a if "beta=" in s.name and s.name.startswith("ipblr")]
    stab = comparisons(data, [(adaptive, f) for f in fixed], "degradation", seeds)
    final = comparisons(data, [(adaptive, f) for f in fixed], "final_return", seeds)
    stable = pair_verdict([r["outcome"] for r in stab])
    if len(stab) < len(fixed):
        stable = "pending"
    pairs = [
        (f"{e}/informative, fixed beta", f"{e}/zero, fixed beta") for e in settings.ENVS
    ]
    speed = comparisons(data, pairs, "auc", seeds)
    cart = [r["outcome"] for r in speed if r["x"].startswith("CartPole/")]
    faster = (
        ("holds" if cart[0] == "better" else "does not hold") if cart else "pending"
    )
    return stab + final + speed, _combine(stable, faster), [stable, faster]


def claim_e(data, fig3, seeds=None):
    rows, spread_rows, matters = [], [], []
    for env in settings.FIG3_ENVS:
        spreads = {}
        for act in settings.FIG3_ACTIVATIONS:
            ks = [f"{env}/D={d} {act}" for d in settings.FIG3_DIMS]
            if not all(k in data for k in ks):
                matters.append("pending")
                continue
            values = [data[k].measure("final_return")[:seeds] for k in ks]
            means = [v.mean() for v in values]
            best, worst = ks[int(np.argmax(means))], ks[int(np.argmin(means))]
            r = comparisons(data, [(best, worst)], "final_return", seeds)
            rows += r
            matters.append(r[0]["outcome"])
            spreads[act] = values
        if len(spreads) == 2:
            diff, ci = _spread_difference(spreads["tanh"], spreads["relu"])
            outcome = "better" if ci[0] > 0 else "worse" if ci[1] < 0 else "tie"
            spread_rows.append({"env": env, "diff": diff, "ci": ci, "outcome": outcome})
    dims = "pending" if "pending" in matters or not matters else pair_verdict(matters)
    relu = pair_verdict([r["outcome"] for r in spread_rows])
    if len(spread_rows) < len(settings.FIG3_ENVS):
        relu = "pending"
    return rows, spread_rows, _combine(dims, relu), [dims, relu]


def _spread_difference(tanh: Sequence[np.ndarray], relu: Sequence[np.ndarray]):
    """Spread (max - min over dims of the mean final_return) of tanh minus relu's,
    with a 95% bootstrap CI (seeds resampled within each configuration)."""
    rng = np.random.default_rng(0)

    def spread(groups, resample):
        means = [
            (g[rng.integers(0, len(g), len(g))] if resample else g).mean()
            for g in groups
        ]
        return max(means) - min(means)

    point = spread(tanh, False) - spread(relu, False)
    boot = [spread(tanh, True) - spread(relu, True) for _ in range(measures.REPS)]
    return float(point), [
        float(np.percentile(boot, 2.5)),
        float(np.percentile(boot, 97.5)),
    ]


def claim_f(data, fig2, seeds=None):
    beta_rows, mse_rows = [], []
    for env in settings.ENVS:
        d = data.get(f"{env}/ipblr")
        if d is None:
            continue
        beta = d.head["beta"][:seeds]
        ratio = beta.max(axis=1) / beta.min(axis=1)
        b = len(d.block_step)
        at = {
            f: float(np.median(beta[:, max(int(f * b) - 1, 0)]))
            for f in (0.1, 0.5, 1.0)
        }
        beta_rows.append({"env": env, "ratio": float(np.median(ratio)), "at": at})
        for name, start in (
            ("first -> last", "mse_first"),
            ("prior -> last", "mse_prior"),
        ):
            logs = np.log(d.head["mse_last"][:seeds] / d.head[start][:seeds]).mean(
                axis=1
            )
            iv = interval(logs, reps=measures.REPS)
            outcome = (
                "better"
                if iv["ci95"][1] < 0
                else "worse"
                if iv["ci95"][0] > 0
                else "tie"
            )
            mse_rows.append({"env": env, "step": name, **iv, "outcome": outcome})
    if len(beta_rows) < len(settings.ENVS):
        return beta_rows, mse_rows, "pending", ["pending", "pending"]
    dynamic = (
        "holds"
        if all(r["ratio"] >= 2 for r in beta_rows)
        else ("does not hold" if all(r["ratio"] < 2 for r in beta_rows) else "partly")
    )
    reduces = pair_verdict(
        [r["outcome"] for r in mse_rows if r["step"] == "first -> last"]
    )
    return beta_rows, mse_rows, _combine(dynamic, reduces), [dynamic, reduces]


def undecided(root: Path) -> set[tuple[str, str]]:
    """The cells to give more seeds, as ``(figure, cell)``: those of every series in a
    comparison of claims (a)-(d) whose CI straddles 0.5 (a *tie*) at its seed count,
    and every Figure 3 cell of an env where a comparison of claim (e) (best against
    worst dim, or tanh's spread against relu's) is a tie: "10 where a verdict is
    borderline". The Figure 3 series that is Figure 2's ipblr run is not flagged: it
    has its seeds already."""
    all_series, data = load_all(root)
    by_key = {key(s): s for items in all_series.values() for s in items}
    rows = claim_a(data, all_series["fig2"])[0] + claim_b(data, all_series["fig2"])[0]
    rows += claim_c(data, all_series["fig2"])[0] + claim_d(data, all_series["fig4a"])[0]
    out = set()
    for row in rows:
        if row["outcome"] == "tie":
            for name in (row["x"], row["y"]):
                s = by_key[name]
                out.add((s.figure, s.cell))
    dims, spreads, _, _ = claim_e(data, all_series["fig3"])
    borderline = {row["x"].split("/")[0] for row in dims if row["outcome"] == "tie"}
    borderline |= {row["env"] for row in spreads if row["outcome"] == "tie"}
    out |= {
        (s.figure, s.cell)
        for s in all_series["fig3"]
        if s.env in borderline and s.figure == "fig3"
    }
    return out
