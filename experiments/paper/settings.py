"""What the reproduction runs: its figures, their cells and the protocol.

The protocol (its fairness rules):

* ``tuning``: base seed 0, 3 seeds, 300 episodes, 4 configurations per agent over its
  own free hyperparameters (:data:`TUNING_GRID`), per env; the paper's value is kept
  where it gives one (BDQN's beta = 100);
* every other figure: base seed 10000 (never a tuning seed), 1000 episodes, each agent
  at the configuration that won its tuning by ``final_return`` (read from the tuning
  folders when the cell runs, never typed in; :data:`TUNED` is the record of what they
  chose, which a test checks against them).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from experiments.command import folder, records
from experiments.figures.suite import (
    PAPER_AGENTS,
    Cell,
    Tuned,
    make_cell,
    point_values,
)
from experiments.paper import extra

# Each agent is tuned over 4 configurations of its own free hyperparameters (equal
# tuning effort); the paper's value is kept where it gives one (BDQN's beta). The
# DeepSea study tunes over the same grid (experiments.deepsea.settings.TUNING_GRID).
TUNING_GRID: dict[str, dict[str, tuple[float, ...]]] = {
    "ipblr": {"sigma": (0.3, 1, 3, 10)},
    "bdqn": {"sigma": (0.03, 0.1, 0.3, 1), "beta": (100,)},
    "noisynet": {"noisy_sigma_0": (0.1, 0.25, 0.5, 1)},
    "dqn": {"eps_decay_steps": (5000, 20000), "eps_end": (0.01, 0.05)},
    "bootdqn": {"prior_scale": (1, 3, 5, 10)},  # K = 20 (its default)
    # su: the two readings of its authors' tabular DeepSea setting
    # (docs/deviations.md, item 20) crossed: the reward regression's noise variance,
    # 1 (master) or 5 (the pull request's version, policy_arg as the noise), and
    # the bootstrap policy's spread, 0.01 (master's policy_arg, nearly greedy on
    # the mean) or 1 (the pull request's unscaled ThompsonPolicy.forward).
    "su": {"noise_variance": (1, 5), "policy_scale": (0.01, 1)},
}
TUNED_KEYS = {agent: tuple(grid) for agent, grid in TUNING_GRID.items()}
# What the tuning chose, env by env (results/paper/tuning/<env>-<agent>; bootdqn's and
# su's results/paper/<agent>-tuning/<env>-<agent>: base seed 0, 3 seeds, 300
# episodes, the best mean final_return). A record, not an input: each cell reads its
# values from those folders when it runs (:func:`tuned`), and a test checks this table
# against them.
TUNED: dict[str, dict[str, dict[str, float]]] = {
    "Acrobot-v1": {
        "ipblr": {"sigma": 0.3},
        "bdqn": {"sigma": 1.0, "beta": 100.0},
        "noisynet": {"noisy_sigma_0": 0.5},
        "dqn": {"eps_decay_steps": 5000.0, "eps_end": 0.01},
        "bootdqn": {"prior_scale": 1.0},
        "su": {"noise_variance": 1.0, "policy_scale": 0.01},
    },
    "CartPole-v1": {
        "ipblr": {"sigma": 3.0},
        "bdqn": {"sigma": 0.1, "beta": 100.0},
        "noisynet": {"noisy_sigma_0": 0.5},
        "dqn": {"eps_decay_steps": 5000.0, "eps_end": 0.01},
        "bootdqn": {"prior_scale": 3.0},
        "su": {"noise_variance": 1.0, "policy_scale": 0.01},
    },
    "MountainCar-v0": {
        "ipblr": {"sigma": 0.3},
        "bdqn": {"sigma": 0.3, "beta": 100.0},
        "noisynet": {"noisy_sigma_0": 0.5},
        "dqn": {"eps_decay_steps": 5000.0, "eps_end": 0.01},
        "bootdqn": {"prior_scale": 3.0},
        "su": {"noise_variance": 1.0, "policy_scale": 1.0},
    },
}
FIGURES = ("tuning", "fig2", "ablation", "fig4a", "target", "fig3")  # the claims'
# The command's figures: the claims', then those outside them (experiments.paper.extra).
ALL_FIGURES = FIGURES + extra.FIGURES
ENVS = ("Acrobot", "CartPole", "MountainCar")
PROTOCOL = {
    "tuning": {"seeds": 3, "seed": 0, "episodes": 300},
    "report": {"seeds": 10, "seed": 10000, "episodes": 1000},
    "fig3": {"seeds": 5, "seed": 10000, "episodes": 1000},
}
REFERENCE_ROWS = 10  # BDQN's reference form refits on 10 x M rows
TARGET_PERIOD = 500  # the target-sensitivity rows' fixed target period (env steps)
FIG3_ENVS = ("MountainCar", "CartPole")
FIG3_DIMS = (2, 6, 128, 256)
FIG3_ACTIVATIONS = ("tanh", "relu")
FIG4A_BETAS = (0.1, 1, 100, 10000)
ROOT = Path("results") / "paper"
# The cells given more seeds where a verdict was close, chosen by hand once the report
# at the protocol's seeds was read: the cells of the series in a tie of claims (a)-(d)
# at 10 seeds (20), and MountainCar's Figure 3 cells, where claim (e) tied at 5 (10).
# Each runs its seeds in parts of the protocol's count. Never computed at run time.
MORE_SEEDS = {
    **{
        ("fig2", f"{env}-{agent}"): 20
        for env in ENVS
        for agent in ("ipblr", "bdqn", "bdqn-reference", "noisynet")
    },
    ("fig2", "MountainCar-dqn"): 20,
    **{
        ("fig3", f"MountainCar-ipblr-D{dim}-{act}"): 10
        for dim in FIG3_DIMS
        for act in FIG3_ACTIVATIONS
        if (dim, act) != (256, "tanh")
    },
}


def tuned(root: Path, env: str, agent: str, figure: str = "tuning") -> dict[str, float]:
    """The tuned values of ``agent`` on ``env``: the point of its tuning folder (in
    ``figure``) with the highest mean ``final_return``, as ``{key: value}`` over
    ``TUNED_KEYS[agent]``."""
    out = root / figure / f"{env}-{agent}"
    try:
        summary = records.read_json(out / folder.SUMMARY)
        config = records.read_json(out / folder.CONFIG)
    except (OSError, ValueError):
        raise ValueError(
            f"no finished tuning run in {out}: run `python -m experiments.paper "
            f"{figure} root={root}` first"
        ) from None
    best = max(summary["points"], key=lambda p: p["final_return"]["mean"])
    return point_values(best, config, TUNED_KEYS[agent])


def figure_envs(figure: str, envs: Sequence[str] | None) -> tuple[str, ...]:
    """The envs ``figure`` runs on, narrowed to ``envs``."""
    if figure in ("tuning", "fig2", "ablation", *extra.FIGURES):
        chosen = ENVS
    elif figure == "fig3":
        chosen = FIG3_ENVS
    else:
        chosen = ("CartPole",)
    if envs is None:
        return chosen
    unknown = [env for env in envs if env not in chosen]
    if unknown:
        raise ValueError(
            f"{figure} runs on {', '.join(chosen)}; not on {', '.join(unknown)}"
        )
    return tuple(env for env in chosen if env in envs)


def reads(env: str, agents: Sequence[str], values, figure: str = "tuning") -> Tuned:
    """The keys ``values(best)`` of a cell on ``env``, ``best`` the tuned values of
    ``agents`` there (:func:`tuned`), read when the cell runs."""
    return Tuned(
        tuple(f"{figure}/{env}-{agent}" for agent in agents),
        lambda root: values({a: tuned(root, env, a, figure) for a in agents}),
    )


def cell(figure, name, env, agent, protocol, **values) -> Cell:
    """:func:`experiments.figures.suite.make_cell`, with the seeds :data:`MORE_SEEDS`
    gives it, in parts of the protocol's."""
    seeds = MORE_SEEDS.get((figure, name))
    if seeds is None:
        return make_cell(figure, name, env, agent, protocol, **values)
    more = {**protocol, "seeds": seeds}
    part = protocol["seeds"]
    return make_cell(figure, name, env, agent, more, part_seeds=part, **values)


def cells(
    figure: str, envs: Sequence[str] | None = None, blr_size: int = 1000
) -> list[Cell]:
    """The cells of ``figure``, in run order (env by env), from the settings alone;
    ``blr_size`` is the M in effect, of which the reference BDQN refits on
    ``REFERENCE_ROWS`` times."""
    if figure not in ALL_FIGURES:
        raise ValueError(f"unknown figure {figure!r}; one of: {', '.join(ALL_FIGURES)}")
    chosen_envs = figure_envs(figure, envs)
    if figure in extra.FIGURES:
        return extra.cells(figure, chosen_envs, PROTOCOL, reads, TUNING_GRID)
    if figure == "tuning":
        return [
            make_cell(
                figure,
                f"{env}-{agent}",
                env,
                agent,
                PROTOCOL["tuning"],
                **TUNING_GRID[agent],
            )
            for env in chosen_envs
            for agent in PAPER_AGENTS
        ]
    protocol = PROTOCOL["fig3" if figure == "fig3" else "report"]
    out = []
    for env in chosen_envs:
        out += FIGURE_CELLS[figure](env, protocol, blr_size)
    return out


def resolved(
    figure: str, root: Path, envs: Sequence[str] | None = None, blr_size: int = 1000
) -> list[Cell]:
    """The cells of ``figure`` with the values they read from ``root``'s tuning."""
    return [c.resolved(root) for c in cells(figure, envs, blr_size)]


def fig2_cells(env: str, protocol, blr_size: int) -> list[Cell]:
    """Every agent; BDQN in its paper form (ipblr's sigma) and tuned form (one run,
    sigma listed), and its reference form refit on ``REFERENCE_ROWS`` x M rows."""

    def bdqn(best):
        # The paper form (ipblr's sigma) and the tuned form: one run over both
        # sigmas, or one sigma where they are the same.
        sigmas = sorted({best["ipblr"]["sigma"], best["bdqn"]["sigma"]})
        sigma = sigmas if len(sigmas) > 1 else sigmas[0]
        return {"sigma": sigma, "beta": best["bdqn"]["beta"]}

    def own(agent):
        return reads(env, (agent,), lambda best: best[agent])

    return [
        cell("fig2", f"{env}-ipblr", env, "ipblr", protocol, tuned=own("ipblr")),
        cell(
            "fig2",
            f"{env}-bdqn",
            env,
            "bdqn",
            protocol,
            tuned=reads(env, ("ipblr", "bdqn"), bdqn),
        ),
        cell(
            "fig2",
            f"{env}-bdqn-reference",
            env,
            "bdqn",
            protocol,
            tuned=own("bdqn"),
            blr_size=REFERENCE_ROWS * blr_size,
        ),
        cell(
            "fig2", f"{env}-noisynet", env, "noisynet", protocol, tuned=own("noisynet")
        ),
        cell("fig2", f"{env}-dqn", env, "dqn", protocol, tuned=own("dqn")),
    ]


def ipblr_sigma_and_bdqn_beta(best) -> dict:
    return {"sigma": best["ipblr"]["sigma"], "beta": best["bdqn"]["beta"]}


def ipblr_sigma(best) -> dict:
    return {"sigma": best["ipblr"]["sigma"]}


def ablation_cells(env: str, protocol, blr_size: int) -> list[Cell]:
    """The two corners of prior x beta rule that Figure 2's ipblr and bdqn are not."""
    return [
        cell(
            "ablation",
            f"{env}-informative-fixed",
            env,
            "ipblr",
            protocol,
            tuned=reads(env, ("ipblr", "bdqn"), ipblr_sigma_and_bdqn_beta),
            beta_rule="fixed",
        ),
        cell(
            "ablation",
            f"{env}-zero-adaptive",
            env,
            "ipblr",
            protocol,
            tuned=reads(env, ("ipblr",), ipblr_sigma),
            prior="zero",
        ),
    ]


def fig4a_cells(env: str, protocol, blr_size: int) -> list[Cell]:
    """ipblr at each fixed beta but BDQN's (the ablation's); adaptive is Figure 2's."""

    def values(best):
        betas = [b for b in FIG4A_BETAS if b != best["bdqn"]["beta"]]
        return {"sigma": best["ipblr"]["sigma"], "beta": betas}

    return [
        cell(
            "fig4a",
            f"{env}-ipblr-fixed",
            env,
            "ipblr",
            protocol,
            tuned=reads(env, ("ipblr", "bdqn"), values),
            beta_rule="fixed",
            # An extreme fixed beta may diverge: that seed is the finding, recorded
            # (summary: diverged_step), not a reason to stop the cell.
            nonfinite="record",
        )
    ]


def target_cells(env: str, protocol, blr_size: int) -> list[Cell]:
    """dqn and noisynet with a target copy every ``TARGET_PERIOD`` steps."""
    return [
        cell(
            "target",
            f"{env}-{agent}-period{TARGET_PERIOD}",
            env,
            agent,
            protocol,
            tuned=reads(env, (agent,), lambda best, agent=agent: best[agent]),
            target_period=TARGET_PERIOD,
        )
        for agent in ("dqn", "noisynet")
    ]


def fig3_cells(env: str, protocol, blr_size: int) -> list[Cell]:
    """ipblr at each feature dim and activation; 256/tanh is Figure 2's ipblr (its
    first seeds)."""
    return [
        cell(
            "fig3",
            f"{env}-ipblr-D{dim}-{act}",
            env,
            "ipblr",
            protocol,
            tuned=reads(env, ("ipblr",), ipblr_sigma),
            feature_dim=dim,
            activation=act,
        )
        for dim in FIG3_DIMS
        for act in FIG3_ACTIVATIONS
        if (dim, act) != (256, "tanh")
    ]


def cell_seeds(figure: str, name: str) -> int:
    """The seeds the settings give the cell ``figure/name``, at the protocol's count."""
    base = PROTOCOL["fig3" if figure == "fig3" else "report"]["seeds"]
    return MORE_SEEDS.get((figure, name), base)


FIGURE_CELLS = {
    "fig2": fig2_cells,
    "ablation": ablation_cells,
    "fig4a": fig4a_cells,
    "target": target_cells,
    "fig3": fig3_cells,
}
