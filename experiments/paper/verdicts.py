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

import numpy as np

from experiments.command.report import interval
from experiments.paper import measures, settings
from experiments.paper.measures import comparisons, spread_difference
from experiments.paper.rules import and_ as _and
from experiments.paper.rules import of as _of
from experiments.paper.series import key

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
    if better == 0:
        return "does not hold"
    return "partly"


def scaled_verdict(hits: int, total: int) -> str:
    """holds on all ``total`` units (envs), partly on some, does not hold on none."""
    if hits == total:
        return "holds"
    if hits:
        return "partly"
    return "does not hold"


def _interval_outcome(low: float, high: float) -> str:
    """better when a difference's CI lies above 0, worse when below, else tie."""
    if low > 0:
        return "better"
    if high < 0:
        return "worse"
    return "tie"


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
    complete = len(paper) == len(settings.ENVS) * len(PAPER_BASELINES)
    return rows, paper, extra, complete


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
        text = f"{measure} better in {better} of {len(paper)} comparisons, worse in "
        if worse:
            text += f"{len(worse)} ({', '.join(worse)})"
        else:
            text += "none"
        texts.append(text)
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


def _env_outcomes(rows: Sequence[Mapping], form: str) -> dict[str, str]:
    """env -> the outcome of the rows whose X is ``form`` there."""
    out = {}
    for r in rows:
        if r["x"].endswith(f"/{form}"):
            env = r["x"].split("/")[0]
            out[env] = r["outcome"]
    return out


def _outcome_envs(outcomes: Mapping[str, str]) -> str:
    """``better on A and B, worse on C, tied on D`` (``better on no env`` when none
    is better; worse and tied only where some env is)."""
    parts = []
    for word, outcome in (("better", "better"), ("worse", "worse"), ("tied", "tie")):
        envs = [env for env, found in outcomes.items() if found == outcome]
        if envs:
            parts.append(f"{word} on {_and(envs)}")
        elif outcome == "better":
            parts.append(f"{word} on no env")
    return ", ".join(parts)


def claim_c(data, fig2, seeds=None):
    """Tuned BDQN against NoisyNet: better on most envs, worse on none."""
    forms = ("bdqn paper", "bdqn tuned", "bdqn reference")
    pairs = [(f"{e}/{f}", f"{e}/noisynet") for f in forms for e in settings.ENVS]
    rows = comparisons(data, pairs, "final_return", seeds)
    outcomes = {form: _env_outcomes(rows, form) for form in forms}
    tuned = outcomes["bdqn tuned"]
    if len(tuned) < len(settings.ENVS):
        return rows, "pending", PENDING
    better, worse = _tally(tuned)
    if better >= 2 and worse == 0:
        verdict = "holds"
    elif better <= worse:
        verdict = "does not hold"
    else:
        verdict = "partly"
    reason = f"tuned BDQN against NoisyNet: {_outcome_envs(tuned)}"
    others = []
    for form in forms:
        if form != "bdqn tuned" and outcomes[form]:
            form_better, form_worse = _tally(outcomes[form])
            name = form.split()[1]
            others.append(f"the {name} form {form_better} better, {form_worse} worse")
    if others:
        reason += f" ({'; '.join(others)})"
    return rows, verdict, reason


def _against(rows: Sequence[Mapping], name) -> str:
    """``better than A, tied with B and C, worse than D`` over the rows' Ys."""
    words = {"better": "better than", "tie": "tied with", "worse": "worse than"}
    parts = []
    for outcome, word in words.items():
        names = [name(r["y"]) for r in rows if r["outcome"] == outcome]
        if names:
            parts.append(f"{word} {_and(names)}")
    return ", ".join(parts)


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
    rows = stab + final + speed
    cart = [r["outcome"] for r in speed if r["x"].startswith("CartPole/")]
    if not cart:
        faster = "pending"
    elif cart[0] == "better":
        faster = "holds"
    else:
        faster = "does not hold"
    verdict = _combine(stable, faster)
    if verdict == "pending":
        return rows, verdict, [stable, faster], PENDING
    better = sum(r["outcome"] == "better" for r in stab)
    word = {"better": "better than", "tie": "tied with", "worse": "worse than"}[cart[0]]
    betas = _against(stab, lambda y: y.split()[-1])  # "...fixed beta=100" -> "beta=100"
    reason = (
        f"adaptive beta's degradation better than {better or 'none'} of {len(stab)} "
        f"fixed betas ({betas}); on CartPole the informative prior's auc at "
        f"beta = 100 is {word} the zero prior's"
    )
    return rows, verdict, [stable, faster], reason


def claim_e(data, fig3, seeds=None):
    """The best dim beats the worst; relu's spread over dims below tanh's."""
    rows = []  # best against worst dim, per env and activation
    spread_rows = []  # tanh's spread against relu's, per env
    matters = []  # the outcome of each best-against-worst comparison, or pending
    for env in settings.FIG3_ENVS:
        spreads = {}
        for act in settings.FIG3_ACTIVATIONS:
            ks = [f"{env}/D={d} {act}" for d in settings.FIG3_DIMS]
            if not all(k in data for k in ks):
                matters.append("pending")
                continue
            values = [data[k].measure("final_return")[:seeds] for k in ks]
            means = [v.mean() for v in values]
            best = ks[int(np.argmax(means))]
            worst = ks[int(np.argmin(means))]
            found = comparisons(data, [(best, worst)], "final_return", seeds)
            rows += found
            matters.append(found[0]["outcome"])
            spreads[act] = values
        if len(spreads) == 2:
            diff, ci = spread_difference(spreads["tanh"], spreads["relu"])
            outcome = _interval_outcome(ci[0], ci[1])
            spread_rows.append({"env": env, "diff": diff, "ci": ci, "outcome": outcome})
    if "pending" in matters or not matters:
        dims = "pending"
    else:
        dims = pair_verdict(matters)
    relu = pair_verdict([r["outcome"] for r in spread_rows])
    if len(spread_rows) < len(settings.FIG3_ENVS):
        relu = "pending"
    verdict = _combine(dims, relu)
    if verdict == "pending":
        return rows, spread_rows, verdict, [dims, relu], PENDING
    return rows, spread_rows, verdict, [dims, relu], _claim_e_reason(rows, spread_rows)


def _claim_e_reason(rows: Sequence[Mapping], spread_rows: Sequence[Mapping]) -> str:
    # "MountainCar/D=256 tanh" -> "MountainCar tanh"
    matter = [
        r["x"].split("/")[0] + " " + r["x"].split()[-1]
        for r in rows
        if r["outcome"] == "better"
    ]
    less = [r["env"] for r in spread_rows if r["outcome"] == "better"]
    others = [
        f"{r['env']}: {r['outcome']}" for r in spread_rows if r["env"] not in less
    ]
    return (
        f"the best dim better than the worst for "
        f"{_of(matter, len(rows), '(env, activation) pairs')}; relu's spread below "
        f"tanh's on {_of(less, len(spread_rows), notes=others)}"
    )


def _mse_rows(d, env: str, seeds) -> list[dict]:
    """The mean over refits of log(MSE after the last iteration / before), per seed,
    from the first iteration and from the prior mean: its CI below 0 is *better*."""
    rows = []
    for name, start in (("first -> last", "mse_first"), ("prior -> last", "mse_prior")):
        ratios = d.head["mse_last"][:seeds] / d.head[start][:seeds]
        logs = np.log(ratios).mean(axis=1)
        iv = interval(logs, reps=measures.REPS)
        low, high = iv["ci95"]
        if high < 0:
            outcome = "better"
        elif low > 0:
            outcome = "worse"
        else:
            outcome = "tie"
        rows.append({"env": env, "step": name, **iv, "outcome": outcome})
    return rows


def claim_f(data, fig2, seeds=None):
    """beta's max/min >= 2 on every env; the last iteration's MSE below the first's."""
    beta_rows = []
    mse_rows = []
    for env in settings.ENVS:
        d = data.get(f"{env}/ipblr")
        if d is None:
            continue
        beta = d.head["beta"][:seeds]
        ratio = beta.max(axis=1) / beta.min(axis=1)
        refits = len(d.block_step)
        at = {}  # fraction of training -> the median beta at its last refit
        for fraction in (0.1, 0.5, 1.0):
            refit = max(int(fraction * refits) - 1, 0)
            at[fraction] = float(np.median(beta[:, refit]))
        beta_rows.append({"env": env, "ratio": float(np.median(ratio)), "at": at})
        mse_rows += _mse_rows(d, env, seeds)
    if len(beta_rows) < len(settings.ENVS):
        return beta_rows, mse_rows, "pending", ["pending", "pending"], PENDING
    dynamic_envs = [r["env"] for r in beta_rows if r["ratio"] >= 2]
    dynamic = scaled_verdict(len(dynamic_envs), len(beta_rows))
    first = [r for r in mse_rows if r["step"] == "first -> last"]
    reduces = pair_verdict([r["outcome"] for r in first])
    lower = [r["env"] for r in first if r["outcome"] == "better"]
    others = []
    for r in first:
        if r["outcome"] == "worse":
            others.append(f"{r['env']}: higher")
        elif r["outcome"] != "better":
            others.append(f"{r['env']}: tie")
    smallest = min(r["ratio"] for r in beta_rows)
    reason = (
        f"beta's max/min at least 2 on {_of(dynamic_envs, len(beta_rows))} "
        f"(smallest {smallest:.3g}); the last iteration's "
        f"MSE below the first's on {_of(lower, len(first), notes=others)}"
    )
    verdict = _combine(dynamic, reduces)
    return beta_rows, mse_rows, verdict, [dynamic, reduces], reason
