"""Each claim's rule in words, as the report prints it before the claim's tables, and
the words its one-line reasons are made of. The rules themselves, in code, are
:mod:`experiments.paper.verdicts`; a test checks the two on hand-made inputs."""

from __future__ import annotations

import textwrap
from collections.abc import Sequence

PAPER = "every baseline the paper ran (BDQN's three forms and NoisyNet)"
DQN = "dqn, which the paper did not run, has a table of its own and changes no verdict."
BOTH = (
    "The claim holds when both parts hold, does not hold when neither does, "
    "else partly."
)

RULES = {
    "a": f"Rule: per env, IP-BLR is *best* there when its final_return is better than, "
    f"or tied with, that of {PAPER}; the claim **holds** when it is best on all 3 "
    f"envs, **partly** when on some, **does not hold** when on none. {DQN}",
    "b": "Rule: IP-BLR against each baseline the paper ran (BDQN's three forms and "
    "NoisyNet) on each env, on jumpstart and on degradation; each part holds when "
    f"every comparison is better, does not hold when none is, else partly. {BOTH} "
    f"{DQN}",
    "c": "Rule: BDQN in its tuned form against NoisyNet on final_return, per env: "
    "**holds** when better on at least 2 of the 3 envs and worse on none, "
    "**does not hold** when better on no more envs than worse, else **partly**; "
    "the paper and reference forms are shown for context.",
    "d": "Rule: *more stable* compares adaptive beta's degradation with each fixed "
    "beta of Figure 4a on CartPole (holds when better than every one, does not hold "
    "when better than none, else partly); *faster at beta = 100* compares the auc of "
    "the informative prior with the zero prior's (BDQN), both at fixed beta 100, on "
    f"CartPole (holds when better). {BOTH}",
    "e": "Rule: *the dim matters* where the best feature dim's final_return is better "
    "than the worst's, per env and activation; *ReLU less sensitive* where tanh's "
    "spread over the dims (max - min of the mean final_return) exceeds relu's with "
    "its CI above 0, per env; each part holds on every one, does not hold on none, "
    f"else partly. {BOTH}",
    "f": "Rule: *dynamic beta* where the median over seeds of beta's max/min over "
    "training is at least 2, per env; *Algorithm 2 reduces the MSE* where the mean "
    "log ratio of the last iteration's MSE to the first's has its CI below 0, per "
    f"env; each part holds on all 3 envs, does not hold on none, else partly. {BOTH}",
}


def paragraph(claim: str) -> list[str]:
    """The claim's rule as the report's lines, wrapped as its other paragraphs are."""
    return textwrap.wrap(
        RULES[claim], 88, break_on_hyphens=False, break_long_words=False
    )


def and_(names: Sequence[str]) -> str:
    """``a``, ``a and b``, ``a, b and c``."""
    names = list(names)
    if len(names) == 1:
        return names[0]
    return ", ".join(names[:-1]) + " and " + names[-1]


def of(
    hits: Sequence[str], total: int, unit: str = "envs", notes: Sequence[str] = ()
) -> str:
    """``all 3 envs``, ``none of 3 envs (notes)``, ``1 of 3 envs (MountainCar;
    notes)``: ``notes`` say why the others are not hits."""
    if len(hits) == total:
        return f"all {total} {unit}"
    count = f"{len(hits)} of" if hits else "none of"
    text = f"{count} {total} {unit}"
    hit_names = [", ".join(hits)] if hits else []
    inside = "; ".join([*hit_names, *notes])
    if inside:
        text += f" ({inside})"
    return text
