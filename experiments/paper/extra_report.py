"""The reproduction report's section outside the paper's claims: bootdqn (what a user
would pick instead), su (the DeepSea study's deep agent with a Bayesian linear head)
and ipblr with its DeepSea deep-exploration option (what that option costs on the
paper's envs), each read against Figure 2's ipblr by the report's own comparison
rule (:func:`experiments.paper.measures.comparisons`)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

from experiments.command import folder, records
from experiments.command.report import interval
from experiments.paper import extra, measures, settings
from experiments.paper.series import Data, Series, key
from experiments.paper.tables import (
    comparison_table,
    measures_table,
    text_lines,
    tuning_points,
    values_text,
)

COMPARED = ("final_return", "auc")
# (X, Y) series names compared per env.
PAIRS = (
    ("bootdqn", "ipblr"),
    ("bootdqn", "dqn"),
    ("su", "ipblr"),
    ("su", "bootdqn"),
    (extra.VARIANT_NAME, "ipblr"),
    (extra.HELD_ONLY_NAME, "ipblr"),
    (extra.VARIANT_NAME, extra.HELD_ONLY_NAME),
)


def tuning_lines(root: Path, agent: str) -> list[str]:
    """``agent``'s tuning (one of :data:`experiments.paper.extra.AGENTS`), per env."""
    figure = extra.tuning_figure(agent)
    lines = [
        "| env | configurations (final_return mean over 3 tuning seeds) | chosen |",
        "|---|---|---|",
    ]
    for env in settings.ENVS:
        out = root / figure / f"{env}-{agent}"
        try:
            summary = records.read_json(out / folder.SUMMARY)
            chosen = settings.tuned(root, env, agent, figure)
        except (OSError, ValueError):
            lines.append(f"| {env} | not run | |")
            continue
        points = tuning_points(summary, agent)
        lines.append(f"| {env} | {points} | {values_text(chosen)} |")
    return lines


def within_ci(data: Mapping[str, Data], x: str, y: str) -> str | None:
    """Where the mean final_return of ``x`` lies against the 95% CI of ``y``'s mean:
    "inside", "below" or "above" (``None`` while either is missing)."""
    if x not in data or y not in data:
        return None
    mean = float(data[x].measure("final_return").mean())
    low, high = interval(data[y].measure("final_return"), reps=measures.REPS)["ci95"]
    if mean < low:
        return "below"
    if mean > high:
        return "above"
    return "inside"


def _introduction() -> str:
    """The section's title and protocol."""
    return f"""\
## Outside the claims: bootdqn, su, and ipblr's deep-exploration option

None is in any claim above; all run on Figure 2's protocol (base seed 10000,
1000 episodes, the paper's network) through the same code.

- **bootdqn** (Bootstrapped DQN with randomized prior functions, K = 20, the
  DeepSea study's positive control): what a user would pick instead. Tuned like
  the paper's agents (`python -m experiments.paper bootdqn-tuning`: base seed 0,
  3 seeds, 300 episodes, prior_scale in {{1, 3, 5, 10}}); its cells run
  {extra.SEEDS} seeds in parts of {extra.PART_SEEDS["bootdqn"]} (`python -m
  experiments.paper bootdqn`: its K members cost about K dqns).
- **su** (Successor Uncertainties: a Bayesian linear regression on the reward,
  carried to Q by successor features; the DeepSea study's deep agent with a
  Bayesian linear head): tuned the same way (`python -m experiments.paper
  su-tuning`, noise_variance in {{1, 5}} x policy_scale in {{0.01, 1}}, the grid
  of its DeepSea tuning), then {extra.SEEDS} seeds in one run (`python -m
  experiments.paper su`), with its presets on these envs (64 successor features,
  Adam 1e-3, a target copy every 500 env steps: copied at every episode's end,
  its successor features and Q diverge on CartPole).
- **ipblr with the DeepSea option** (`python -m experiments.paper deep`):
  ipblr's tuned sigma with the option series the DeepSea study chose for it
  (most seeds solved at N = 20, then the sooner), draw held for an episode;
  beside it, ipblr with only the draw held (added after the option's first
  rows showed a cost), which tells the option's own cost from the held draw's.
  Chosen: `{extra.VARIANT_NAME}` ([the DeepSea report]({extra.DEEPSEA_REPORT})).
"""


def section(
    root: Path, data: Mapping[str, Data], fig2: Sequence[Series], extra_series
) -> list[str]:
    """The whole section: protocol, tuning, measures, comparisons and the
    readings (bootdqn and su against the paper's agents; the option's cost)."""
    lines = text_lines(_introduction())
    for agent in extra.AGENTS:
        lines += [f"{agent}'s tuning:", "", *tuning_lines(root, agent), ""]
    if not any(key(s) in data for s in extra_series):
        return lines + ["No run of this section has finished yet.", ""]
    ipblr = [s for s in fig2 if s.name == "ipblr"]
    dqn = [s for s in fig2 if s.name == "dqn"]
    shown = [
        s for env in settings.ENVS for s in ipblr + dqn + extra_series if s.env == env
    ]
    lines += [
        *measures_table(data, shown, ("final_return", "auc", "steps")),
        "",
    ]
    pairs = [(f"{env}/{x}", f"{env}/{y}") for env in settings.ENVS for x, y in PAIRS]
    rows = []
    for measure in COMPARED:
        rows += measures.comparisons(data, pairs, measure)
    if rows:
        lines += [*comparison_table(rows), ""]
    lines += cost_lines(data)
    return lines


def cost_lines(data: Mapping[str, Data]) -> list[str]:
    """The option's cost: per env, where the mean final_return of ipblr with the
    option, and of ipblr with only the draw held, lies against the 95% CI of Figure
    2's ipblr (the goal stated before the runs: inside); and the same for su."""
    lines = []
    for name, what in (
        (extra.VARIANT_NAME, "**What the option costs:**"),
        (extra.HELD_ONLY_NAME, "Beside it,"),
        ("su", "**su beside Figure 2's ipblr:**"),
    ):
        lines += [cost_text(data, name, what), ""]
    return lines


def cost_text(data: Mapping[str, Data], name: str, what: str) -> str:
    done = {}  # env -> where the mean lies, for the envs run
    for env in settings.ENVS:
        where = within_ci(data, f"{env}/{name}", f"{env}/ipblr")
        if where is not None:
            done[env] = where
    if not done:
        return f"{what} `{name}` on the paper's envs: not run yet."
    inside = [env for env, r in done.items() if r == "inside"]
    text = (
        f"{what} `{name}`'s mean final_return lies inside the 95% CI of Figure 2's "
        f"ipblr on {len(inside)} of {len(done)} envs run"
    )
    if inside:
        text += f" ({', '.join(inside)})"
    for side in ("below", "above"):
        envs = [env for env, r in done.items() if r == side]
        if envs:
            text += f"; {side} it on {', '.join(envs)}"
    pending = [env for env in settings.ENVS if env not in done]
    if pending:
        text += f"; not run on {', '.join(pending)}"
    return text + "."
