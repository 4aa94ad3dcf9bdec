"""Successor Uncertainties at its authors' protocol: the ``authors`` figure.

    python -m experiments.deepsea authors [--list] [cells=[N20-*]]

su at the protocol of its authors' tabular DeepSea code
(``DavidJanz/successor_uncertainties_tabular``; :data:`ipblr_jax.agents.su.AUTHORS`,
with a warm-up of one episode), in each reading of their noise and their bootstrap
policy's spread (:data:`READINGS`), with bsuite's mapping per seed, base seed 10000
and bsuite's budget of 10,000 episodes. Four series, each stated here before its
runs:

* the protocol (``N<size>-su-authors``) at :data:`SIZES`, in the primary reading, and
  the other readings at N = 20 (``N20-su-authors-<reading>``);
* the one-factor ablation (``N<size>-su-authors-<factor>``) at
  :data:`ABLATION_SIZES`: from the protocol, one factor set to su's library default
  (:data:`ABLATION`), and the other readings;
* the network psis (``N<size>-su-authors-psi-<design>``) at :data:`PSI_SIZES`:
  psi designs that keep what the table gives (:data:`PSI_DESIGNS`), each written
  once the ablation's N = 20 row had run;
* stochastic DeepSea (``stochastic-N<size>-su-authors``) at
  :data:`STOCHASTIC_SIZES`, the stochastic figure's protocol, beside its bootdqn
  cells.

Every cell records both learning times: bsuite's (the fraction of bad episodes so far
under 0.9) and the authors' (:func:`experiments.deepsea.measures.authors_learning_time`:
a greedy test episode every 10 training episodes, solved at 10 tests in a row that
reach the treasure, the learning time the episodes before the first of those 10). A
run stops once every seed has solved by both. Sizes are bsuite's: the authors' grid of
size N has N - 1 steps, so their N = 20 is N = 19 here, and each size here is one
step deeper than theirs of the same N (docs/deviations.md).
"""

from __future__ import annotations

from pathlib import Path

from experiments.deepsea import settings
from experiments.deepsea.measures import TESTS_IN_A_ROW
from experiments.deepsea.settings import CONTROL_MAPPING, common_words
from experiments.figures.suite import Cell, make_cell
from ipblr_jax.agents import su

FIGURES = ("authors",)
AGENT = "su"
# The protocol's sizes: bsuite's, and N = 100 (the largest of the authors' DeepSea
# spec, ``specs/deepsea_su.json`` env_size), 5 seeds there.
SIZES = (10, 14, 20, 30, 40, 50, 100)
SEEDS = {100: 5}  # every other size: 10 seeds, in parts of 5 from N = 30
# The readings of the noise variance and the bootstrap policy's spread (su.SUHParams'
# docs, docs/deviations.md item 20). The first is the primary one, the protocol's.
READINGS = {
    # master (50fdac1) at policy_arg 5, the runs of the authors' table below:
    # models/linear_uncertainty.py fixes the noise variance at 1 (scale = 1 +
    # phi^T Sigma phi), core/policies.py ThompsonPolicy.forward scales the spread by
    # policy_arg.
    "master": {"noise_variance": 1.0, "policy_scale": 5.0},
    # master's own spec, specs/deepsea_su.json "policy_arg": 1e-2.
    "spec": {"noise_variance": 1.0, "policy_scale": 0.01},
    # pull request 1 (merge 0b619d3): the noise variance is policy_arg (5 in its
    # spec), the spread unscaled.
    "pr1": {"noise_variance": 5.0, "policy_scale": 1.0},
}
PRIMARY = "master"
READING_SIZE = 20
# The authors' code's learning times (their count, their runs of master at
# policy_arg 5, 2 or 3 seeds a size), by the authors' N (bsuite's N + 1): the
# goal's anchor.
AUTHORS_TABLE = {
    20: (230, 240, 240),
    30: (490, 930, 660),
    40: (1730, 1430),
    50: (3110, 2650),
}
AUTHORS_MEDIAN = {20: 240, 30: 660, 40: 1580, 50: 2880}
# The goal, stated before the runs: at its authors' protocol (the primary reading)
# su solves every size on at least half its seeds, with a median learning time, the
# authors' count, at most GOAL_RATIO x the authors' code's median at N = 20, 30, 40
# and 50 (AUTHORS_MEDIAN). It is set beside bootdqn's cells of the control figure.
GOAL_RATIO = 2.0
# The one-factor ablation: each factor's su default, set alone on the protocol.
# "first" is su's first updates: its warm-up of 100 steps (at N = 30 the whole
# episodes nearest above, 120, as the episode schedule needs whole episodes). The
# schedule factor is su's whole default schedule: one Adam step after each env
# step (N an episode, against the protocol's 40), the draw still held an episode
# and the loop's block still an episode (block=episode: a test every 10 episodes).
ABLATION_SIZES = (20, 30)
ABLATION = {
    "psi": {"psi": "mlp"},
    "ties": {"ties": "first"},
    "targets": {"target_net": "copied"},
    "schedule": {"schedule": "step", "sgd_steps": 1, "block": "episode"},
    "gamma": {"gamma": 0.99},
    "phi": {"phi_init": "lecun"},
    "first": {"warmup": None},  # filled per size by first_warmup
}
# What we expect, written before the runs. The table's psi = 1 on every pair never
# visited makes one draw of w rate every novel pair alike for a whole episode, and
# random ties make its acts there a fair coin: we expect deep exploration to depend on
# these two, each set to su's default losing most seeds at N = 30 (solved on fewer
# than half) and learning later at N = 20 (P(learns sooner) against the protocol
# under 0.5, its CI clear of 0.5). The targets, the schedule, gamma, phi's
# initialisation and the first updates we expect to change the learning time by
# less (at most a factor 2 in the median, the same seeds solved at N = 20), and the
# readings little at N = 20 (where the authors' code solves in each) but the
# spec's near-greedy spread (0.01) to solve fewer seeds at N = 30.
EXPECTED_CARRIERS = ("psi", "ties")
# Network psis that keep what the table gives, written once the ablation's N = 20 row
# had run and before any of their runs. There the table is what carries deep
# exploration: with psi=mlp (all else the protocol's) no seed of 10 solves N = 20,
# each reaching the treasure 1 to 3 times in 10,000 episodes, where the ties, the
# targets and the schedule each set to su's default still solve all 10. The table
# gives every pair never visited the same psi, 1: one draw of w rates all of them
# alike, 1^T w~, for a whole episode, so an episode whose draw rates the unknown
# above the known goes to an untried action at every state it meets; and a visit
# moves only its own rows. Each design is psi = 1 + f(obs) (su's psi=one_plus,
# psi=local), the rest of the protocol as it is:
PSI_DESIGNS = {
    # f an MLP (ReLU) whose output layer starts at zero: it keeps the table's
    # start (psi = 1 at every pair), not its locality (f's layers are every
    # state's, so a visit moves psi at the states never visited too).
    "one_plus": {"psi": "one_plus"},
    # f = W tanh(E[s]), E's per-cell rows starting at zero and no biases: it keeps
    # the start and the locality (a state never visited keeps psi = 1 exactly, its
    # row without a gradient), while the visited states share W. It needs one-hot
    # states, as the table does: it tests whether a low-rank network with the
    # table's two properties explores as the table does.
    "local": {"psi": "local"},
}
PSI_SIZES = (20, 30, 50)
# What we expect, written before their runs: local solves N = 20, 30 and 50 on at
# least half its seeds, as the table does (it keeps both properties); one_plus
# solves N = 20 on fewer seeds than the table and N = 30 on fewer than half (its
# start is gone once its shared layers train). A Bayesian linear head on a neural
# psi that solves N >= 30 on half its seeds would be what no anchor here shows.
STOCHASTIC_SIZES = (10, 20)
TEST_EVERY = 10  # training episodes between two greedy tests
CHUNK_BLOCKS = TEST_EVERY  # a block is an episode: a chunk, and a test, per 10


def first_warmup(size: int) -> int:
    """su's default warm-up (100 steps, its DeepSea preset), rounded up to whole
    episodes of ``size`` steps."""
    return -(-100 // size) * size


def protocol_words(size: int, reading: str = PRIMARY) -> dict:
    """The run keys of su at its authors' protocol on DeepSea ``size``, in
    ``reading``: :data:`ipblr_jax.agents.su.AUTHORS`, a warm-up of one episode, the
    reading's noise and spread, and a greedy test every :data:`TEST_EVERY`
    episodes."""
    return {
        **su.AUTHORS,
        **READINGS[reading],
        "warmup": size,
        "eval_every": TEST_EVERY * size,
        "eval_episodes": 1,
        "chunk_blocks": CHUNK_BLOCKS,
        "solve_tests": TESTS_IN_A_ROW,
    }


def ablation_words(size: int, factor: str) -> dict:
    """The protocol's keys at ``size`` with ``factor`` (:data:`ABLATION`) set to su's
    default."""
    words = {**protocol_words(size), **ABLATION[factor]}
    if factor == "first":
        words["warmup"] = first_warmup(size)
    return words


def cell(name: str, size: int, values: dict) -> Cell:
    """su at ``size`` with ``values``: the control's protocol (mapping per seed, base
    seed 10000, 10,000 episodes, the stop), :data:`SEEDS`' seeds (else 10), in parts
    of 5 from N = 30."""
    common = common_words("control", CONTROL_MAPPING)
    protocol = {**common, "seeds": SEEDS.get(size, common["seeds"])}
    part_seeds = settings.LARGE_SEEDS if size >= settings.LARGE_SIZE else None
    return make_cell(
        "authors",
        name,
        "DeepSea",
        AGENT,
        protocol,
        part_seeds=part_seeds,
        size=size,
        **values,
    )


def reading_cells(size: int) -> list[Cell]:
    """The protocol at ``size`` in each reading but the primary one."""
    return [
        cell(f"N{size}-su-authors-{reading}", size, protocol_words(size, reading))
        for reading in READINGS
        if reading != PRIMARY
    ]


def protocol_cells() -> list[Cell]:
    out = [cell(f"N{size}-su-authors", size, protocol_words(size)) for size in SIZES]
    return out + reading_cells(READING_SIZE)


def ablation_cells() -> list[Cell]:
    out = []
    for size in ABLATION_SIZES:
        for factor in ABLATION:
            name = f"N{size}-su-authors-{factor}"
            out.append(cell(name, size, ablation_words(size, factor)))
        if size != READING_SIZE:
            out += reading_cells(size)
    return out


def psi_cells() -> list[Cell]:
    """Each of :data:`PSI_DESIGNS` at :data:`PSI_SIZES`, on the protocol."""
    return [
        cell(
            f"N{size}-su-authors-psi-{design}",
            size,
            {**protocol_words(size), **values},
        )
        for design, values in PSI_DESIGNS.items()
        for size in PSI_SIZES
    ]


def stochastic_cells() -> list[Cell]:
    """su at its authors' protocol on stochastic DeepSea: the stochastic figure's
    budget (:data:`experiments.deepsea.settings.STOCHASTIC_EPISODES`, no early
    stop)."""
    out = []
    for size in STOCHASTIC_SIZES:
        values = {**protocol_words(size), "stochastic": "true"}
        del values["solve_tests"]
        common = common_words("stochastic", CONTROL_MAPPING)
        del common["solve_return"]
        out.append(
            make_cell(
                "authors",
                f"stochastic-N{size}-su-authors",
                "DeepSea",
                AGENT,
                {**common, "episodes": settings.STOCHASTIC_EPISODES},
                size=size,
                **values,
            )
        )
    return out


def cells(figure: str, envs=None, blr_size: int = 1000) -> list[Cell]:
    """The ``authors`` figure's cells, in the order they run: the protocol to N = 50
    and its readings, the ablation, the network psis to N = 30, stochastic DeepSea,
    the network psis at N = 50, the protocol at N = 100."""
    del envs, blr_size
    if figure != "authors":
        raise ValueError(f"no figure {figure!r} here")
    protocol = protocol_cells()
    first = [c for c in protocol if _size(c) <= 50]
    last = [c for c in protocol if _size(c) > 50]
    designs = psi_cells()
    small = [c for c in designs if _size(c) <= 30]
    large = [c for c in designs if _size(c) > 30]
    return first + ablation_cells() + small + stochastic_cells() + large + last


def _size(c: Cell) -> int:
    return int(dict(w.partition("=")[::2] for w in c.words)["size"])


def resolved(figure: str, root: Path) -> list[Cell]:
    return cells(figure)
