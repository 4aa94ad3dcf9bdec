"""The reproduction's verdicts: each claim of Section 6 from its comparisons.

Each claim's rule is here, and in words in :data:`experiments.paper.rules.RULES`
(printed in the report before the claim's tables); each claim returns its verdict with
its reason, one line generated from the same comparisons.
Claims (a) and (b) judge IP-BLR against the paper's own baselines (BDQN's three forms
and NoisyNet); dqn, which the paper did not run, is compared too and stated apart,
and changes no verdict. **pending** while a run a claim needs is not finished.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.paper import measures, settings
from experiments.paper.measures import comparisons, spread_difference
from experiments.paper.rules import and_ as _and
from experiments.paper.rules import of as _of
from experiments.paper.series import key, load_all
from experiments.report import interval

PAPER_BASELINES = ("bdqn paper", "bdqn tuned", "bdqn reference", "noisynet")
NOT_IN_PAPER = "dqn"  # compared and stated, never counted in a verdict
PENDING = "a run it needs is not finished"


def pair_verdict(outcomes: Sequence[str]) -> str:
    """holds: every comparison better; does not hold: none better; else partly."""
    if not outcomes:
        return "pending"
    better = sum(o == "better" for o in outcomes)
    if better == len(outcomes):
        return "holds"
    return "does not hold" if better == 0 else "partly"


def scaled_verdict(hits: int, total: int) -> str:
    """holds on all ``total`` units (envs), partly on some, does not hold on none."""
    return "holds" if hits == total else "partly" if hits else "does not hold"


def _combine(*verdicts: str) -> str:
    if "pending" in verdicts:
        return "pending"
    if all(v == "holds" for v in verdicts):
        return "holds"
    if all(v == "does not hold" for v in verdicts):
        return "does not hold"
    return "partly"


def by_env(rows: Sequence[Mapping]) -> dict[str, dict[str, list[str]]]:
    """Per env of the rows (X against each Y): outcome -> the names of those Ys."""
    out: dict[str, dict[str, list[str]]] = {}
    for r in rows:
        env, name = r["y"].split("/", 1)
        out.setdefault(env, {"better": [], "tie": [], "worse": []})
        out[env][r["outcome"]].append(name)
    return out


def _ipblr_rows(data, measure, seeds):
    """ipblr against the paper's baselines and against dqn, per env, on ``measure``:
    ``(rows, paper rows, dqn rows, whether every paper pair is there)``."""
    names = (*PAPER_BASELINES, NOT_IN_PAPER)
    pairs = [(f"{e}/ipblr", f"{e}/{b}") for e in settings.ENVS for b in names]
    rows = comparisons(data, pairs, measure, seeds)
    paper = [r for r in rows if not r["y"].endswith(f"/{NOT_IN_PAPER}")]
    extra = [r for r in rows if r["y"].endswith(f"/{NOT_IN_PAPER}")]
    return rows, paper, extra, len(paper) == len(settings.ENVS) * len(PAPER_BASELINES)


def _dqn_text(extra: Sequence[Mapping], what: str = "") -> str:
    """Where dqn beats ipblr, ``what`` naming the measure: ``on all 3 envs``."""
    beats = [env for env, o in by_env(extra).items() if o["worse"]]
    if not beats:
        return f"{what}on no env"
    if len(beats) == len(settings.ENVS):
        return f"{what}on all {len(beats)} envs"
    return f"{what}on {_and(beats)}"


def claim_a(data, fig2, seeds=None):
    """Best (better than or tied with every paper baseline) on all, some, no envs."""
    rows, paper, extra, complete = _ipblr_rows(data, "final_return", seeds)
    if not complete:  # a missing pair could still turn it
        return rows, "pending", PENDING
    envs = by_env(paper)
    best = [env for env, o in envs.items() if not o["worse"]]
    verdict = scaled_verdict(len(best), len(settings.ENVS))
    reason = f"best on {_of(best, len(settings.ENVS))}"
    beaten = [
        f"on {env} by {_and(o['worse'])}" for env, o in envs.items() if o["worse"]
    ]
    if beaten:
        reason += "; beaten " + ", ".join(beaten)
    if extra:
        reason += f"; dqn, not run in the paper, beats it {_dqn_text(extra)}"
    return rows, verdict, reason


def claim_b(data, fig2, seeds=None):
    """Better jumpstart, and less degradation, than the paper's baselines: every
    comparison better, some, none."""
    rows, verdicts, texts, dqn = [], [], [], []
    for measure in ("jumpstart", "degradation"):
        found, paper, extra, complete = _ipblr_rows(data, measure, seeds)
        rows += found
        verdicts.append(pair_verdict([r["outcome"] for r in paper]))
        if not complete:
            verdicts[-1] = "pending"
            continue
        better = sum(r["outcome"] == "better" for r in paper)
        worse = [r["y"] for r in paper if r["outcome"] == "worse"]
        texts.append(
            f"{measure} better in {better} of {len(paper)} comparisons, worse in "
            + (f"{len(worse)} ({', '.join(worse)})" if worse else "none")
        )
        if extra:
            dqn.append(_dqn_text(extra, f"on {measure} "))
    verdict = _combine(*verdicts)
    if verdict == "pending":
        return rows, verdict, verdicts, PENDING
    reason = "; ".join(texts)
    if dqn:
        reason += f"; dqn, not run in the paper, beats it {', '.join(dqn)}"
    return rows, verdict, verdicts, reason


def _tally(outcomes: Mapping[str, str]) -> tuple[int, int]:
    values = list(outcomes.values())
    return values.count("better"), values.count("worse")


def claim_c(data, fig2, seeds=None):
    """Tuned BDQN against NoisyNet: better on most envs, worse on none."""
    forms = ("bdqn paper", "bdqn tuned", "bdqn reference")
    pairs = [(f"{e}/{f}", f"{e}/noisynet") for f in forms for e in settings.ENVS]
    rows = comparisons(data, pairs, "final_return", seeds)
    outcomes = {
        f: {
            r["x"].split("/")[0]: r["outcome"] for r in rows if r["x"].endswith(f"/{f}")
        }
        for f in forms
    }
    tuned = outcomes["bdqn tuned"]
    if len(tuned) < len(settings.ENVS):
        return rows, "pending", PENDING
    better, worse = _tally(tuned)
    verdict = (
        "holds"
        if better >= 2 and worse == 0
        else "does not hold"
        if better <= worse
        else "partly"
    )
    found = {
        o: [e for e, t in tuned.items() if t == o] for o in ("better", "worse", "tie")
    }
    words = (("better", "better"), ("worse", "worse"), ("tied", "tie"))
    reason = "tuned BDQN against NoisyNet: " + ", ".join(
        f"{word} on {_and(found[o]) if found[o] else 'no env'}"
        for word, o in words
        if found[o] or o == "better"
    )
    others = [
        f"the {f.split()[1]} form {_tally(outcomes[f])[0]} better, "
        f"{_tally(outcomes[f])[1]} worse"
        for f in forms
        if f != "bdqn tuned" and outcomes[f]
    ]
    if others:
        reason += f" ({'; '.join(others)})"
    return rows, verdict, reason


def _against(rows: Sequence[Mapping], name) -> str:
    """``better than A, tied with B and C, worse than D`` over the rows' Ys."""
    words = {"better": "better than", "tie": "tied with", "worse": "worse than"}
    return ", ".join(
        f"{word} {_and(names)}"
        for outcome, word in words.items()
        if (names := [name(r["y"]) for r in rows if r["outcome"] == outcome])
    )


def claim_d(data, fig4a, seeds=None):
    """Adaptive beta stabler than each fixed beta; informative faster at beta 100."""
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
    verdict = _combine(stable, faster)
    if verdict == "pending":
        return stab + final + speed, verdict, [stable, faster], PENDING
    better = sum(r["outcome"] == "better" for r in stab)
    word = {"better": "better than", "tie": "tied with", "worse": "worse than"}[cart[0]]
    reason = (
        f"adaptive beta's degradation better than {better or 'none'} of {len(stab)} "
        "fixed betas "
        f"({_against(stab, lambda y: y.split()[-1])}); on CartPole the informative "
        f"prior's auc at beta = 100 is {word} the zero prior's"
    )
    return stab + final + speed, verdict, [stable, faster], reason


def claim_e(data, fig3, seeds=None):
    """The best dim beats the worst; relu's spread over dims below tanh's."""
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
            diff, ci = spread_difference(spreads["tanh"], spreads["relu"])
            outcome = "better" if ci[0] > 0 else "worse" if ci[1] < 0 else "tie"
            spread_rows.append({"env": env, "diff": diff, "ci": ci, "outcome": outcome})
    dims = "pending" if "pending" in matters or not matters else pair_verdict(matters)
    relu = pair_verdict([r["outcome"] for r in spread_rows])
    if len(spread_rows) < len(settings.FIG3_ENVS):
        relu = "pending"
    verdict = _combine(dims, relu)
    if verdict == "pending":
        return rows, spread_rows, verdict, [dims, relu], PENDING
    matter = [  # "MountainCar/D=256 tanh" -> "MountainCar tanh"
        r["x"].split("/")[0] + " " + r["x"].split()[-1]
        for r in rows
        if r["outcome"] == "better"
    ]
    less = [r["env"] for r in spread_rows if r["outcome"] == "better"]
    others = [
        f"{r['env']}: {r['outcome']}" for r in spread_rows if r["env"] not in less
    ]
    reason = (
        f"the best dim better than the worst for "
        f"{_of(matter, len(rows), '(env, activation) pairs')}; relu's spread below "
        f"tanh's on {_of(less, len(spread_rows), notes=others)}"
    )
    return rows, spread_rows, verdict, [dims, relu], reason


def _mse_rows(d, env: str, seeds) -> list[dict]:
    """The mean over refits of log(MSE after the last iteration / before), per seed,
    from the first iteration and from the prior mean: its CI below 0 is *better*."""
    rows = []
    for name, start in (("first -> last", "mse_first"), ("prior -> last", "mse_prior")):
        logs = np.log(d.head["mse_last"][:seeds] / d.head[start][:seeds]).mean(axis=1)
        iv = interval(logs, reps=measures.REPS)
        low, high = iv["ci95"]
        outcome = "better" if high < 0 else "worse" if low > 0 else "tie"
        rows.append({"env": env, "step": name, **iv, "outcome": outcome})
    return rows


def claim_f(data, fig2, seeds=None):
    """beta's max/min >= 2 on every env; the last iteration's MSE below the first's."""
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
        mse_rows += _mse_rows(d, env, seeds)
    if len(beta_rows) < len(settings.ENVS):
        return beta_rows, mse_rows, "pending", ["pending", "pending"], PENDING
    dynamic_envs = [r["env"] for r in beta_rows if r["ratio"] >= 2]
    dynamic = scaled_verdict(len(dynamic_envs), len(beta_rows))
    first = [r for r in mse_rows if r["step"] == "first -> last"]
    reduces = pair_verdict([r["outcome"] for r in first])
    lower = [r["env"] for r in first if r["outcome"] == "better"]
    others = [
        f"{r['env']}: {'higher' if r['outcome'] == 'worse' else 'tie'}"
        for r in first
        if r["outcome"] != "better"
    ]
    reason = (
        f"beta's max/min at least 2 on {_of(dynamic_envs, len(beta_rows))} "
        f"(smallest {min(r['ratio'] for r in beta_rows):.3g}); the last iteration's "
        f"MSE below the first's on {_of(lower, len(first), notes=others)}"
    )
    return beta_rows, mse_rows, _combine(dynamic, reduces), [dynamic, reduces], reason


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
    dims, spreads = claim_e(data, all_series["fig3"])[:2]
    borderline = {row["x"].split("/")[0] for row in dims if row["outcome"] == "tie"}
    borderline |= {row["env"] for row in spreads if row["outcome"] == "tie"}
    out |= {
        (s.figure, s.cell)
        for s in all_series["fig3"]
        if s.env in borderline and s.figure == "fig3"
    }
    return out
