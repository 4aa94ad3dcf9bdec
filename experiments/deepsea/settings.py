"""What the DeepSea study runs: bsuite's ``deep_sea`` protocol, its figures and
cells.

The protocol: 10,000 episodes per size; a seed's learning time is the first episode at
which the fraction of its episodes so far that missed the treasure (return < 0.5)
falls below 0.9, and it solves the size if that happens within the budget. A run stops
early once every seed has solved (``solve_return=0.5``). Every size keeps the same BLR
schedule in env steps (a refit every 2000 steps) and bsuite's baseline replay
capacity of 10,000 (a 1e5 buffer of 2500-wide observations would be 2 GB per seed).
Each agent is tuned on N = 10 over :data:`TUNING_GRID`.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from experiments.command import folder, records
from experiments.figures.suite import (
    PAPER_AGENTS,
    Cell,
    Tuned,
    make_cell,
    point_values,
)
from ipblr_jax.harness.history import FLAGS, bad_episodes, learning_time_of

ROOT = Path("results") / "deepsea"
FIGURES = ("tuning", "sizes", "prior", "draw", "control", "stochastic")
# Each agent is tuned over 4 configurations of its own free hyperparameters (equal
# tuning effort), the grid of the paper's study (experiments.paper.settings, as every
# study tunes; a test checks that the two are the same); BDQN keeps the paper's beta.
TUNING_GRID: dict[str, dict[str, tuple[float, ...]]] = {
    "ipblr": {"sigma": (0.3, 1, 3, 10)},
    "bdqn": {"sigma": (0.03, 0.1, 0.3, 1), "beta": (100,)},
    "noisynet": {"noisy_sigma_0": (0.1, 0.25, 0.5, 1)},
    "dqn": {"eps_decay_steps": (5000, 20000), "eps_end": (0.01, 0.05)},
    "bootdqn": {"prior_scale": (1, 3, 5, 10)},  # K = 20 (its default)
    # su: the two readings of its authors' tabular DeepSea setting
    # (docs/deviations.md, item 20) crossed (noise variance x the bootstrap policy's
    # spread).
    "su": {"noise_variance": (1, 5), "policy_scale": (0.01, 1)},
}
TUNED_KEYS = {agent: tuple(grid) for agent, grid in TUNING_GRID.items()}
# The sizes figure's agents, each tuned on N = 10 over its grid in TUNING_GRID: a new
# agent is its name here (its tuning and size cells follow, with bsuite's mapping per
# seed), and a cell given more seeds is a line of MORE_SEEDS below.
AGENTS = PAPER_AGENTS
# The control figure: bootdqn (Bootstrapped DQN with randomized prior functions,
# bsuite's reference agent for deep_sea) at every size, and the paper agents it is
# read against at CONTROL_PAIR_SIZES, all with bsuite's action mapping per seed.
CONTROL = "bootdqn"
# Agents with a Bayesian linear head built to explore deeply, judged against the
# control: each is tuned on N = 10 like the others and runs at every size beside
# bootdqn, with the mapping per seed. Successor Uncertainties (su): the goal, stated
# before its runs, is to solve every size that bootdqn solves on at least half its
# seeds, with a median learning time within 2x bootdqn's.
DEEP_AGENTS = ("su",)
# Sizes past bsuite's 50 for a deep agent, 5 seeds each (the study's rule at N >= 30),
# run once its N = 50 cell had finished: its authors' DeepSea runs go to N = 100, and
# su's unsolved N = 50 (its whole budget, 10 seeds) took 39 minutes, so 5 seeds at
# N = 100 fit in a day of CPU. Not chosen from su's results at any size.
DEEP_MORE_SIZES = {"su": (100,)}
# su's options, each run beside its default (the size cells): the mean of w (sgd, the
# authors'; posterior, the regression's own mean) at N = 20; and the authors' update
# schedule, 40 Adam steps an episode (sgd_steps = 40 / N a step: 4 at N = 10, 2 at
# N = 20) against one a step, chosen from the authors' spec before the runs, to test
# whether the schedule explains su's slow learning at N = 10 and 20. Then, added
# once those had run and before its own run, N = 30 with sgd_steps = 2 (60 Adam steps
# an episode, the nearest whole rate at or above the authors' 40 / 30 a step), at the
# control's 10 seeds: whether the authors' rate of updates carries su past N = 20.
OPTION_CELLS = {
    "N20-su-posterior": ("su", 20, {"mean": "posterior"}),
    "N10-su-sgd4": ("su", 10, {"sgd_steps": 4}),
    "N20-su-sgd2": ("su", 20, {"sgd_steps": 2}),
    "N30-su-sgd2": ("su", 30, {"sgd_steps": 2}),
}
CONTROL_PAIRED = ("dqn", "ipblr")
CONTROL_PAIR_SIZES = (10, 14, 20)
SIZES = (10, 14, 20, 30, 40, 50)
TUNING_SIZE = 10
EPISODES = 10_000
SOLVE_RETURN = 0.5  # the treasure is 1 (less a 0.01 cost per right move), else <= 0
BUFFER_SIZE = 10_000
PROTOCOL = {
    "tuning": {"seeds": 3, "seed": 0},
    "sizes": {"seeds": 10, "seed": 10000},
    "prior": {"seeds": 10, "seed": 10000},
    "draw": {"seeds": 10, "seed": 10000},
    "control": {"seeds": 10, "seed": 10000},
    "stochastic": {"seeds": 10, "seed": 10000},
    "pilot": {"seeds": 3, "seed": 0},  # experiments.deepsea.deep: the tuning seeds
    "deep": {"seeds": 10, "seed": 10000},
}
# The CPU budget: an agent that never solves costs 10,000 x N steps a seed, about
# 70 min for 10 seeds at N = 50 on a 2-core CPU. From this size on a cell runs 5 seeds.
LARGE_SIZE = 30
LARGE_SEEDS = 5
# The cells at N >= LARGE_SIZE given the protocol's 10 seeds, chosen by hand once their
# first 5 were read (the control, whose reach the report reads at every size, and the
# deep figure's N = 30, its largest size), each in parts of LARGE_SEEDS. Never
# computed at run time.
MORE_SEEDS = {
    **{("control", f"N{size}-bootdqn"): 10 for size in (30, 40, 50)},
    # The agents judged against the control, at the control's 10 seeds from the
    # start (stated before their runs, not chosen from their results).
    **{
        ("control", f"N{size}-{agent}"): 10
        for size in (30, 40, 50)
        for agent in DEEP_AGENTS
    },
    ("control", "N30-su-sgd2"): 10,  # beside su's N = 30 cell, the same seeds
    **{
        ("deep", f"N30-{agent}{series}"): 10
        for agent in ("ipblr", "bdqn")
        for series in ("", "-hyperprior", "-targets", "-both")
    },
}
# The prior figure separates ipblr's two differences from bdqn, the informative prior
# and the adaptive beta: with the sizes cells (ipblr = informative + adaptive, bdqn =
# zero + fixed) its two cells make the 2 x 2 at each of these sizes. Each takes the
# tuned values of the agent it shares the beta rule with, so within a beta rule only
# the prior differs.
PRIOR_SIZES = (10, 14, 20)
PRIOR_CELLS = {  # cell suffix -> (agent, the run keys that swap its prior)
    "informative-fixed": ("bdqn", {"prior": "informative"}),
    "zero-adaptive": ("ipblr", {"prior": "zero"}),
}
FACTORIAL = {  # (prior, beta rule) -> (figure, cell suffix)
    ("informative", "adaptive"): ("sizes", "ipblr"),
    ("zero", "adaptive"): ("prior", "zero-adaptive"),
    ("informative", "fixed"): ("prior", "informative-fixed"),
    ("zero", "fixed"): ("sizes", "bdqn"),
}
# The draw figure: Algorithm 1 draws new exploration noise at every env step (a
# Thompson draw, or NoisyNet's noise). Its cells hold one draw for a whole episode
# (draw=episode, as RLSVI and Bootstrapped DQN hold theirs), each with its agent's
# tuned values from the per-step draw, not retuned; dqn has no draw to hold. Each
# pairs with the sizes cell of its agent and size.
DRAW_SIZES = (10, 14, 20)
DRAW_AGENTS = ("ipblr", "bdqn", "noisynet")
# The stochastic figure: bsuite's deep_sea_stochastic (stochastic=true: a right move
# fails with probability 1 / N, and the treasure's reward carries N(0, 1) noise), for
# the control, the deep agent and ipblr (whose noise precision, fitted by the
# evidence, has real noise to fit here), at these sizes, with the mapping per seed
# and each agent's tuned values from the deterministic N = 10 (not retuned). An
# episode is bad by bsuite's flag (a "left" on the diagonal), not by its noisy
# return; the learning time is the same rule on those flags. Each cell pairs with the
# control figure's deterministic cell of its agent and size, where there is one.
# Its budget: a fixed 2,000 episodes, with no early stop. Under the deterministic
# protocol's stop (every seed solved) its first N = 10 runs stopped within 310
# episodes at chance: the random policy's bad fraction there is 0.909, and a seed
# whose first episode is not bad has "learned" at episode 1. So the figure reads what
# each agent does in a fixed budget, the treasure rate over its last episodes beside
# bsuite's learning time; 2,000 is what the CPU allows bootdqn (about 400 env steps/s
# over 10 seeds: 10,000 episodes at N = 20 would take 80 minutes a cell).
STOCHASTIC_SIZES = (10, 20, 30)
STOCHASTIC_AGENTS = (CONTROL, *DEEP_AGENTS, "ipblr")
STOCHASTIC_EPISODES = 2000


# The action mapping of the paper agents' tuning, sizes, prior and draw cells:
# gymnax's one mapping from key(0), shared by every seed, as all of them ran before a
# mapping per seed (bsuite's) existed and became the DeepSea default; their folders'
# config.json has no mapping and reads so. The control figure and bootdqn's tuning
# draw bsuite's mapping per seed (CONTROL_MAPPING).
MAPPING = "shared"
CONTROL_MAPPING = "seed"


def with_seeds(figure: str, name: str, common: dict, size: int) -> tuple[dict, int]:
    """``common`` with the seeds of cell ``figure/name`` at ``size``, and its part
    size: the protocol's; from LARGE_SIZE on, LARGE_SEEDS (the CPU budget), or
    :data:`MORE_SEEDS`' in parts of LARGE_SEEDS."""
    if (figure, name) in MORE_SEEDS:
        return {**common, "seeds": MORE_SEEDS[(figure, name)]}, LARGE_SEEDS
    if size >= LARGE_SIZE:
        return {**common, "seeds": LARGE_SEEDS}, None
    return common, None


def common_words(figure: str, mapping: str = MAPPING) -> dict:
    return {
        **PROTOCOL[figure],
        "mapping": mapping,
        "episodes": EPISODES,
        "solve_return": SOLVE_RETURN,
        "buffer_size": BUFFER_SIZE,
        "nonfinite": "record",  # a diverged seed counts as unsolved; the rest run on
    }


def seed_learning_times(out: Path) -> list[dict]:
    """Per point of a finished folder: its label, hparams, run index and the learning
    time of every seed (``None``: not solved within its episodes)."""
    summary = records.read_json(out / folder.SUMMARY)
    arrays = np.load(out / folder.METRICS)
    points = []
    for point in summary["points"]:
        # A folder of several runs keeps each run's arrays under "run<i>/".
        prefix = f"run{point['run']}/"
        if prefix + "episode_count" not in arrays:
            prefix = ""
        returns = arrays[prefix + "episode_return"][point["point"]]
        counts = arrays[prefix + "episode_count"][point["point"]]
        flags = arrays.get(prefix + FLAGS[0])  # stochastic DeepSea: bsuite's flags
        flags = [None] * len(counts) if flags is None else flags[point["point"]]
        times = [
            learning_time_of(
                bad_episodes(r[:c], SOLVE_RETURN, None if f is None else f[:c])
            )
            for r, c, f in zip(returns, counts, flags, strict=True)
        ]
        episodes = [int(c) for c in counts]
        points.append({**point, "learning_times": times, "episodes": episodes})
    return points


def score(times: Sequence[int | None], budget: int) -> float:
    """Mean learning time, an unsolved seed counting as the budget + 1."""
    return float(np.mean([budget + 1 if t is None else t for t in times]))


def tuned(root: Path, agent: str, episodes: int = EPISODES) -> dict[str, float]:
    """The tuning point of ``agent`` with the lowest mean learning time."""
    out = root / "tuning" / f"N{TUNING_SIZE}-{agent}"
    try:
        points = seed_learning_times(out)
        config = records.read_json(out / folder.CONFIG)
    except (OSError, ValueError):
        raise ValueError(
            f"no finished tuning run in {out}: run `python -m experiments.deepsea "
            f"tuning root={root}` first"
        ) from None
    best = min(points, key=lambda p: score(p["learning_times"], episodes))
    return point_values(best, config, TUNED_KEYS[agent])


def reads(agent: str) -> Tuned:
    """``agent``'s tuned values (:func:`tuned`), read when the cell runs."""
    return Tuned((f"tuning/N{TUNING_SIZE}-{agent}",), lambda root: tuned(root, agent))


def mapping_of(agent: str) -> str:
    """The action mapping of ``agent``'s cells outside the control: the shared one for
    the paper agents (:data:`MAPPING`), bsuite's per seed for any other."""
    return MAPPING if agent in PAPER_AGENTS else CONTROL_MAPPING


def size_cell(figure, name, agent, size, mapping=None, **values) -> Cell:
    """A cell of ``agent`` at ``size`` on its tuned values, its seeds by
    :func:`with_seeds`, its mapping :func:`mapping_of` unless given."""
    common = common_words(figure, mapping or mapping_of(agent))
    protocol, part_seeds = with_seeds(figure, name, common, size)
    return make_cell(
        figure,
        name,
        "DeepSea",
        agent,
        protocol,
        tuned=reads(agent),
        part_seeds=part_seeds,
        size=size,
        **values,
    )


def cells(figure: str, envs=None, blr_size: int = 1000) -> list[Cell]:
    """The cells of ``figure``: ``N<size>-<agent>``, by size then agent, from the
    settings alone."""
    del blr_size
    if envs is not None:
        raise ValueError("envs does not apply to DeepSea; use cells=[N10-*] to narrow")
    if figure == "tuning":
        return tuning_cells()
    if figure == "control":
        return control_cells()
    if figure == "stochastic":
        return [
            stochastic_cell(size, agent)
            for size in STOCHASTIC_SIZES
            for agent in STOCHASTIC_AGENTS
        ]
    if figure == "draw":
        return [
            size_cell(figure, f"N{size}-{agent}-episode", agent, size, draw="episode")
            for size in DRAW_SIZES
            for agent in DRAW_AGENTS
        ]
    if figure == "prior":
        return [
            size_cell(figure, f"N{size}-{suffix}", agent, size, **swap)
            for size in PRIOR_SIZES
            for suffix, (agent, swap) in PRIOR_CELLS.items()
        ]
    return [
        size_cell(figure, f"N{size}-{agent}", agent, size)
        for size in SIZES
        for agent in AGENTS
    ]


def stochastic_cell(size: int, agent: str) -> Cell:
    """``agent`` on stochastic DeepSea at ``size``: the mapping per seed, its tuned
    values, :data:`STOCHASTIC_EPISODES` episodes and no early stop."""
    common = common_words("stochastic", CONTROL_MAPPING)
    del common["solve_return"]  # no early stop: the whole budget
    protocol, part_seeds = with_seeds("stochastic", f"N{size}-{agent}", common, size)
    return make_cell(
        "stochastic",
        f"N{size}-{agent}",
        "DeepSea",
        agent,
        {**protocol, "episodes": STOCHASTIC_EPISODES},
        tuned=reads(agent),
        part_seeds=part_seeds,
        size=size,
        stochastic="true",
    )


def tuning_cells() -> list[Cell]:
    """Every agent at N = TUNING_SIZE over its grid, with its mapping
    (:func:`mapping_of`)."""
    out = []
    for agent in (*AGENTS, CONTROL, *DEEP_AGENTS):
        mapping = mapping_of(agent)
        out.append(
            make_cell(
                "tuning",
                f"N{TUNING_SIZE}-{agent}",
                "DeepSea",
                agent,
                common_words("tuning", mapping),
                size=TUNING_SIZE,
                **TUNING_GRID[agent],
            )
        )
    return out


def control_cells() -> list[Cell]:
    """bootdqn and the DEEP_AGENTS at every size (a deep agent also at its
    DEEP_MORE_SIZES), dqn and ipblr at CONTROL_PAIR_SIZES, then the OPTION_CELLS, all
    with the mapping per seed, each with its tuned values from N = 10."""
    seed = CONTROL_MAPPING
    out = [
        size_cell("control", f"N{size}-{agent}", agent, size, seed)
        for agent in (CONTROL, *DEEP_AGENTS)
        for size in (*SIZES, *DEEP_MORE_SIZES.get(agent, ()))
    ]
    for size in CONTROL_PAIR_SIZES:
        for agent in CONTROL_PAIRED:
            out.append(size_cell("control", f"N{size}-{agent}", agent, size, seed))
    for name, (agent, size, values) in OPTION_CELLS.items():
        out.append(size_cell("control", name, agent, size, seed, **values))
    return out


def resolved(figure: str, root: Path) -> list[Cell]:
    """The cells of ``figure`` with the values they read from ``root``'s tuning."""
    return [c.resolved(root) for c in cells(figure)]
