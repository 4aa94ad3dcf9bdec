"""Beyond the paper's claims, on its three envs at Figure 2's protocol: what a user
would pick instead, and what deep exploration costs the BLR head there.

* ``bootdqn-tuning`` and ``su-tuning``: bootdqn (Bootstrapped DQN with randomized
  prior functions, the DeepSea study's positive control) and su (Successor
  Uncertainties, the DeepSea study's deep agent with a Bayesian linear head) tuned
  like the paper's agents: base seed 0, 3 seeds, 300 episodes, over their grids in
  :data:`experiments.paper.settings.TUNING_GRID`.
* ``bootdqn`` and ``su``: each at its tuned values, base seed 10000, 10 seeds, 1000
  episodes. bootdqn's K = 20 members cost about 20 dqns (docs/performance.md: about
  250 env steps/s summed over 10 seeds on a 2-core CPU), so its cells' seeds run in
  parts of :data:`PART_SEEDS` (the report reads them as the cell); su runs near
  dqn's speed, its 10 seeds in one run.
* ``deep``: ipblr with the option series that the DeepSea study chose for it
  (:data:`VARIANT`, stated here from the DeepSea report), on ipblr's tuned sigma for
  the env, base seed 10000, 10 seeds, 1000 episodes: against Figure 2's ipblr it
  measures what the option costs on the paper's envs; beside it, ipblr with only the
  draw held for an episode (:data:`HELD_ONLY`), which tells the option's cost from
  the held draw's.

None of these is in any of the paper's claims (a)-(f); the report shows them apart.
"""

from __future__ import annotations

from experiments.figures.suite import Cell, make_cell

# The agents beside the paper's: each has a tuning figure, "<agent>-tuning", and a
# figure of its cells, "<agent>".
AGENTS = ("bootdqn", "su")
FIGURES = ("bootdqn-tuning", "bootdqn", "su-tuning", "su", "deep")
SEEDS = 10  # an agent's cell's seeds, as the other agents'
PART_SEEDS = {"bootdqn": 5, "su": None}  # bootdqn's 20 members cost about 20 dqns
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


def cells(figure: str, envs, protocol, reads, grid) -> list[Cell]:
    """The cells of one of :data:`FIGURES` on ``envs``; ``protocol`` maps "tuning"
    and "report" to their words, ``reads(env, agents, values, figure)`` is the
    keys a cell reads from the tuning of ``agents``
    (:func:`experiments.paper.settings.reads`), ``grid`` each agent's tuning grid
    (:data:`experiments.paper.settings.TUNING_GRID`)."""
    agent = figure.removesuffix("-tuning")
    if agent in AGENTS and figure == tuning_figure(agent):
        return [
            make_cell(
                figure,
                f"{env}-{agent}",
                env,
                agent,
                protocol["tuning"],
                **grid[agent],
            )
            for env in envs
        ]
    if agent in AGENTS:
        return [
            make_cell(
                figure,
                f"{env}-{agent}",
                env,
                agent,
                {**protocol["report"], "seeds": SEEDS},
                tuned=reads(env, (agent,), _own(agent), tuning_figure(agent)),
                part_seeds=PART_SEEDS[agent],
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


def _own(agent: str):
    """``best -> agent's tuned values``, for :func:`reads`."""
    return lambda best: best[agent]


def tuning_figure(agent: str) -> str:
    """The figure that tunes ``agent`` (one of :data:`AGENTS`)."""
    return f"{agent}-tuning"
