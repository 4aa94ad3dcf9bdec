"""The BLR head made to explore deeply: the pilot and the ``deep`` figure's cells.

Two options of the BLR agents (docs/deviations.md items 16 and 19): a hyperprior that
bounds the noise precision (``beta_prior_nu``, ``beta_prior_s0``) and targets from a
posterior draw (``targets``). Every cell here holds the draw for an episode
(``draw=episode``) and draws bsuite's action mapping per seed, like the control.

* ``pilot``, on the tuning seeds (base seed 0, 3 seeds): at N = 10 and 14, ipblr with
  ``targets=draw`` (the torso's TD targets follow the draw) against ``draw-head`` (they
  stay on the mean), of which :func:`pilot_choice` picks the one the ``deep`` figure
  runs; and at N = 10 the hyperprior's tuning, ``N10-<agent>-hyperprior``: ``nu`` over
  :data:`NU_GRID` at one ``s0`` (:data:`S0`), the agent's other values held at its
  tuned ones. bdqn's beta is fixed, and a fixed beta is the hyperprior's ``nu -> inf``
  limit (beta pinned at ``1 / s0^2``): its hyperprior cells run the adaptive eq (16)
  rule under the prior.
* ``deep``: ipblr and bdqn at :data:`DEEP_SIZES`, four series each, the 2 x 2 of the
  two options (:data:`SERIES`), on the agent's tuned values.
"""

from __future__ import annotations

from pathlib import Path

from experiments.deepsea import settings
from experiments.deepsea.settings import (
    CONTROL_MAPPING,
    TUNING_SIZE,
    common_words,
    score,
    seed_learning_times,
    tuned,
    with_seeds,
)
from experiments.figures.suite import Cell, Tuned, make_cell

DEEP_AGENTS = ("ipblr", "bdqn")
DEEP_SIZES = (10, 14, 20, 30)
PILOT_SIZES = (10, 14)
PILOT_TARGETS = ("draw", "draw-head")  # the first wins a tie: the whole mechanism
NU_GRID = (10, 100, 1000, 10000)
S0 = 0.1  # a TD target's noise scale: beta stays below about (M + nu) / (nu s0^2)
SERIES = {  # suffix -> (hyperprior, draw targets)
    "": (False, False),
    "-hyperprior": (True, False),
    "-targets": (False, True),
    "-both": (True, True),
}
HELD = {"draw": "episode"}
# The ipblr variant that the paper's envs run (experiments.paper, figure ``deep``),
# fixed before its cells ran: of the three option series, the most seeds solved at
# CHOICE_SIZES[0]; a tie goes to the lower mean learning time (unsolved seeds at the
# budget + 1) there, then at each next size; then to SERIES' order.
OPTION_SERIES = ("-hyperprior", "-targets", "-both")
CHOICE_SIZES = (20, 14)


def held_words(figure: str) -> dict:
    return {**common_words(figure, CONTROL_MAPPING), **HELD}


def hyperprior_words(agent: str) -> dict:
    """The keys that switch the hyperprior on for ``agent`` (bdqn: an adaptive beta)."""
    return {"beta_rule": "paper"} if agent == "bdqn" else {}


FIGURES = ("pilot", "deep")


def cells(figure: str, envs=None, blr_size: int = 1000) -> list[Cell]:
    """The study's cells: :func:`experiments.deepsea.settings.cells`, and this
    module's two figures, from the settings alone."""
    if figure == "pilot":
        return pilot_cells() + hyperprior_tuning_cells()
    if figure == "deep":
        return deep_cells()
    return settings.cells(figure, envs, blr_size)


def resolved(figure: str, root: Path) -> list[Cell]:
    """The cells of ``figure`` with the values they read from ``root``."""
    return [c.resolved(root) for c in cells(figure)]


def finished_points(out: Path, what: str, figure: str, root: Path) -> list[dict]:
    """:func:`seed_learning_times` of ``out``; a ValueError, naming ``what`` and the
    command that makes it, when ``out`` holds no finished run."""
    try:
        return seed_learning_times(out)
    except (OSError, ValueError):
        raise ValueError(
            f"no finished {what} in {out}: run `python -m experiments.deepsea "
            f"{figure} root={root}` first"
        ) from None


def pilot_cells() -> list[Cell]:
    return [
        make_cell(
            "pilot",
            f"N{size}-ipblr-{targets}",
            "DeepSea",
            "ipblr",
            held_words("pilot"),
            tuned=settings.reads("ipblr"),
            size=size,
            targets=targets,
        )
        for size in PILOT_SIZES
        for targets in PILOT_TARGETS
    ]


def pilot_choice(root: Path) -> str:
    """The targets variant with the lower mean learning time over the pilot's cells
    (unsolved seeds at the budget + 1, every size weighted alike)."""
    totals = {}
    for targets in PILOT_TARGETS:
        total = 0.0
        for size in PILOT_SIZES:
            out = root / "pilot" / f"N{size}-ipblr-{targets}"
            (point,) = finished_points(out, "pilot run", "pilot", root)
            total += score(point["learning_times"], settings.EPISODES)
        totals[targets] = total
    return min(PILOT_TARGETS, key=lambda t: totals[t])  # min keeps the first of a tie


def hyperprior_tuning_cells() -> list[Cell]:
    return [
        make_cell(
            "pilot",
            f"N{TUNING_SIZE}-{agent}-hyperprior",
            "DeepSea",
            agent,
            held_words("pilot"),
            tuned=settings.reads(agent),
            size=TUNING_SIZE,
            **hyperprior_words(agent),
            beta_prior_nu=NU_GRID,
            beta_prior_s0=S0,
        )
        for agent in DEEP_AGENTS
    ]


def tuned_nu(root: Path, agent: str) -> float:
    """The hyperprior tuning's ``nu`` with the lowest mean learning time."""
    out = root / "pilot" / f"N{TUNING_SIZE}-{agent}-hyperprior"
    points = finished_points(out, "hyperprior tuning", "pilot", root)
    best = min(points, key=lambda p: score(p["learning_times"], settings.EPISODES))
    return float(best["hparams"]["beta_prior_nu"])


def best_variant(root: Path, agent: str = "ipblr") -> str:
    """The suffix (one of :data:`OPTION_SERIES`) of ``agent``'s best deep series by the
    rule above; a ValueError names the first cell that has not finished."""
    keys = {}
    for suffix in OPTION_SERIES:
        key = []
        for size in CHOICE_SIZES:
            out = root / "deep" / f"N{size}-{agent}{suffix}"
            (point,) = finished_points(out, "deep run", "deep", root)
            times = point["learning_times"]
            if not key:
                key.append(-sum(t is not None for t in times))
            key.append(score(times, settings.EPISODES))
        keys[suffix] = tuple(key)
    return min(OPTION_SERIES, key=lambda s: keys[s])  # min keeps the first of a tie


def variant_values(root: Path, agent: str, suffix: str) -> dict:
    """The run keys that series ``suffix`` adds to ``agent``'s tuned values (the
    hyperprior's tuned nu and s0, the pilot's targets); :data:`HELD` apart."""
    prior, draw = SERIES[suffix]
    values = {}
    if prior:
        values.update(hyperprior_words(agent))
        values.update(beta_prior_nu=tuned_nu(root, agent), beta_prior_s0=S0)
    if draw:
        values["targets"] = pilot_choice(root)
    return values


def variant_reads(agent: str, suffix: str) -> Tuned:
    """What a deep cell of ``agent``'s series ``suffix`` reads when it runs: the
    agent's tuning, and the pilot cells that choose its options."""
    prior, draw = SERIES[suffix]
    names = [f"tuning/N{TUNING_SIZE}-{agent}"]
    if prior:
        names.append(f"pilot/N{TUNING_SIZE}-{agent}-hyperprior")
    if draw:
        names += [
            f"pilot/N{size}-ipblr-{targets}"
            for size in PILOT_SIZES
            for targets in PILOT_TARGETS
        ]

    def values(root: Path) -> dict:
        return {**tuned(root, agent), **variant_values(root, agent, suffix)}

    return Tuned(tuple(names), values)


def deep_cells() -> list[Cell]:
    """ipblr and bdqn at every deep size, each series; at N >= LARGE_SIZE the seeds
    :func:`experiments.deepsea.settings.with_seeds` gives."""
    out = []
    for size in DEEP_SIZES:
        for agent in DEEP_AGENTS:
            for suffix in SERIES:
                name = f"N{size}-{agent}{suffix}"
                common = held_words("deep")
                protocol, part_seeds = with_seeds("deep", name, common, size)
                out.append(
                    make_cell(
                        "deep",
                        name,
                        "DeepSea",
                        agent,
                        protocol,
                        tuned=variant_reads(agent, suffix),
                        part_seeds=part_seeds,
                        size=size,
                    )
                )
    return out
