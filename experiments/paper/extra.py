"""Beyond the paper's claims, on its three envs at Figure 2's protocol: what a user
would pick instead, and what deep exploration costs the BLR head there.

* ``bootdqn-tuning``: bootdqn (Bootstrapped DQN with randomized prior functions, the
  DeepSea study's positive control) tuned like the paper's agents: base seed 0, 3
  seeds, 300 episodes, ``prior_scale`` over
  :data:`experiments.figures.suite.TUNING_GRID`.
* ``bootdqn``: bootdqn at its tuned ``prior_scale``, base seed 10000, 1000 episodes.
  Its K = 20 members cost about 20 dqns (docs/performance.md: about 250 env steps/s
  summed over 10 seeds on a 2-core CPU), so a cell's 10 seeds run in parts of
  :data:`PART_SEEDS`, which the report reads as the cell.
* ``deep``: ipblr with the option series that the DeepSea study chose for it
  (:data:`VARIANT`, stated here from the DeepSea report), on ipblr's tuned sigma for
  the env, base seed 10000, 10 seeds, 1000 episodes: against Figure 2's ipblr it
  measures what the option costs on the paper's envs; beside it, ipblr with only the
  draw held for an episode (:data:`HELD_ONLY`), which tells the option's cost from
  the held draw's.

None of these is in any of the paper's claims (a)-(f); the report shows them apart.
"""

from __future__ import annotations

from experiments.figures.suite import TUNING_GRID, Cell, make_cell

FIGURES = ("bootdqn-tuning", "bootdqn", "deep")
AGENT = "bootdqn"
SEEDS = 10  # a bootdqn cell's seeds, as the other agents'
PART_SEEDS = 5  # in runs of 5 seeds: 20 members cost about 20 dqns
# The deep figure's second cell per env: ipblr with only the draw held for an episode
# (as every DeepSea deep cell holds it), which tells the option's own cost from the
# held draw's. Added after the option's first rows showed a cost on CartPole.
HELD_ONLY = "-episode"
HELD_ONLY_NAME = "ipblr, draw held for an episode"
HELD = {"draw": "episode"}
# ipblr's option series that the deep figure runs: the DeepSea study's choice (its
# report, results/deepsea/REPORT.md, section "Deep exploration": of the three option
# series, the most seeds solved at N = 20, then the sooner), stated here by hand so
# that this study reads no other study's folder; a test checks it against that
# study's rule. Its suffix, its name and the run keys it adds to ipblr's tuned values.
VARIANT = "-targets"
VARIANT_NAME = "ipblr + draw targets"
VARIANT_WORDS = {**HELD, "targets": "draw"}
DEEPSEA_REPORT = "../deepsea/REPORT.md"  # from this study's REPORT.md


def cells(figure: str, envs, protocol, reads) -> list[Cell]:
    """The cells of one of :data:`FIGURES` on ``envs``; ``protocol`` maps "tuning"
    and "report" to their words, ``reads(env, agents, values, figure)`` is the
    keys a cell reads from the tuning of ``agents``
    (:func:`experiments.paper.settings.reads`)."""
    if figure == "bootdqn-tuning":
        return [
            make_cell(
                figure,
                f"{env}-{AGENT}",
                env,
                AGENT,
                protocol["tuning"],
                **TUNING_GRID[AGENT],
            )
            for env in envs
        ]
    if figure == "bootdqn":
        return [
            make_cell(
                figure,
                f"{env}-{AGENT}",
                env,
                AGENT,
                {**protocol["report"], "seeds": SEEDS},
                tuned=reads(env, (AGENT,), own, "bootdqn-tuning"),
                part_seeds=PART_SEEDS,
            )
            for env in envs
        ]
    return [
        make_cell(
            figure,
            f"{env}-ipblr{name}",
            env,
            "ipblr",
            protocol["report"],
            tuned=reads(env, ("ipblr",), lambda best: best["ipblr"]),
            **words,
        )
        for env in envs
        for name, words in ((VARIANT, VARIANT_WORDS), (HELD_ONLY, HELD))
    ]


def own(best) -> dict:
    """bootdqn's tuned values."""
    return best[AGENT]
