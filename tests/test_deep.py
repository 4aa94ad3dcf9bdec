"""The two deep-exploration options of the BLR head: targets from a posterior draw
(``targets=draw|draw-head``) and the hyperprior on beta (``beta_prior_nu``), at the
agent's head update, against closed forms worked out in float64."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import linen as nn

from ipblr_jax import blr
from ipblr_jax.agents import Batch
from ipblr_jax.agents.blr_head import BLRAgent, BLRState
from ipblr_jax.config import HParams, default_hparams, make_config

GAMMA, SIGMA, BETA, ROWS = 0.9, 10.0, 1e4, 50  # beta n sigma^2 = 5e7: a tight fit


def blr_hparams(agent: str = "ipblr", **values) -> HParams:
    """A BLR agent's hyperparameters: ``lr``, ``gamma`` and the head's own."""
    return default_hparams(agent, **values)


def with_head(hp: HParams, **values) -> HParams:
    """``hp`` with some of the head's own options (``sigma``, ``beta``, ...) changed."""
    return hp._replace(options=hp.options._replace(**values))


class Identity(nn.Module):
    """Features = observations: the head's regression on one-hot states, alone."""

    @nn.compact
    def __call__(self, obs):
        return obs


def head_agent(agent: str, num_states: int, num_actions: int, **changes) -> BLRAgent:
    static = make_config("Probe-TwoStep", agent, feature_dim=num_states, **changes)
    return BLRAgent(static, Identity(), num_actions)


def posterior(mean, stddev) -> blr.BLRPosterior:
    """``N(mean, diag(stddev^2))`` per action (``[A, D]`` each)."""
    mean, stddev = jnp.asarray(mean, jnp.float32), jnp.asarray(stddev, jnp.float32)
    eye = jnp.broadcast_to(jnp.eye(mean.shape[-1]), mean.shape + mean.shape[-1:])
    return blr.BLRPosterior(mean, eye, stddev)


def chain_batch(num_states: int, num_actions: int) -> Batch:
    """``ROWS`` rows per (state, action) of a chain: state s -> s + 1, reward 1 on
    leaving the last state, which terminates."""
    states = np.repeat(np.arange(num_states), ROWS * num_actions)
    actions = np.tile(np.repeat(np.arange(num_actions), ROWS), num_states)
    eye = np.eye(num_states + 1, num_states, dtype=np.float32)
    last = states == num_states - 1
    return Batch(
        obs=jnp.asarray(eye[states]),
        action=jnp.asarray(actions, jnp.int32),
        reward=jnp.asarray(last, jnp.float32),
        next_obs=jnp.asarray(eye[states + 1]),
        terminated=jnp.asarray(last),
    )


def refits(agent, state, batch, keys, hp=None):
    """The head update at each key: ``(states, metrics)`` stacked over keys."""
    hp = hp or blr_hparams(agent.static.agent, gamma=GAMMA, sigma=SIGMA, beta=BETA)
    update = jax.jit(jax.vmap(lambda k: agent.head_update(state, hp, batch, None, k)))
    return update(keys)


def shrink(n: int, sigma: float = SIGMA, beta: float = BETA) -> float:
    """One-hot features, n equal targets: the refit mean is c y + (1 - c) m_p."""
    return beta * n * sigma**2 / (1 + beta * n * sigma**2)


def test_draw_targets_carry_the_downstream_spread_up_the_chain():
    """A chain s0 -> s1 -> s2 -> end (one action, the zero prior, beta fixed). With
    the mean's targets each refit is the same; with one draw per refit the value of
    s0 is c gamma w~(s1) exactly, so its spread over refits is c gamma times s1's
    posterior spread, and grows with it."""
    keys = jax.random.split(jax.random.key(3), 400)
    batch = chain_batch(3, 1)
    spreads = []
    for tau in (0.1, 0.5, 2.0):  # s1's posterior standard deviation
        belief = posterior([[0.5, 0.8, 1.0]], [[0.1, tau, 0.1]])
        for targets in ("mean", "draw"):
            agent = head_agent("bdqn", 3, 1, targets=targets)
            state = BLRState({}, {}, belief, jnp.float32(BETA))
            if targets == "draw":
                state = state._replace(target_draw=jnp.zeros((1, 3)))
            new, _ = refits(agent, state, batch, keys)
            upstream = np.asarray(new.posterior.mean[:, 0, 0], np.float64)
            if targets == "mean":
                assert np.ptp(upstream) == 0  # the same refit at every key
                np.testing.assert_allclose(
                    upstream, shrink(ROWS) * GAMMA * 0.8, rtol=1e-6
                )
                continue
            drawn = np.asarray(new.target_draw[:, 0, 1], np.float64)  # w~(s1)
            np.testing.assert_allclose(
                upstream, shrink(ROWS) * GAMMA * drawn, rtol=1e-5, atol=1e-6
            )
            spreads.append(np.std(upstream))
            # the draws are the posterior's: mean 0.8 and spread tau (400 draws)
            assert abs(np.mean(drawn) - 0.8) < 4 * tau / math.sqrt(400)
            assert abs(np.std(drawn) / tau - 1) < 0.15
    ratios = np.array(spreads) / (np.array([0.1, 0.5, 2.0]) * GAMMA * shrink(ROWS))
    np.testing.assert_allclose(ratios, 1.0, atol=0.15)
    assert spreads[0] < spreads[1] < spreads[2]


def test_probe_two_step_fixed_point_is_the_means_in_expectation():
    """Probe-TwoStep at the mean's fixed point Q(s0) = gamma, Q(s1) = 1 (both actions,
    the informative prior there, beta fixed). The mean's targets refit to it
    exactly. Draw targets leave s1 (terminal: no bootstrap) exactly there, and move
    s0 in expectation only by the max's optimism: with independent N(1, tau^2)
    values of the two actions, E max = 1 + tau / sqrt(pi), so E Q'(s0) = gamma +
    c gamma tau / sqrt(pi), which vanishes as the posterior concentrates."""
    batch = chain_batch(2, 2)
    fixed = np.array([[GAMMA, 1.0], [GAMMA, 1.0]])
    keys = jax.random.split(jax.random.key(5), 2000)
    for tau in (0.0, 0.05, 0.3):
        belief = posterior(fixed, [[0.01, tau], [0.01, tau]])
        for targets in ("mean", "draw-head"):
            agent = head_agent("ipblr", 2, 2, targets=targets, beta_rule="fixed")
            state = BLRState({}, {}, belief, jnp.float32(BETA))
            new, _ = refits(agent, state, batch, keys)
            mean = np.asarray(new.posterior.mean, np.float64)  # [K, A, D]
            np.testing.assert_allclose(mean[..., 1], 1.0, rtol=1e-6)
            optimism = shrink(ROWS) * GAMMA * tau / math.sqrt(math.pi)
            if targets == "mean" or tau == 0:
                np.testing.assert_allclose(mean[..., 0], GAMMA, rtol=1e-6)
                continue
            # Monte Carlo: 2000 draws, the max's sd is under tau: 4 standard errors
            error = np.mean(mean[..., 0], 0) - GAMMA - optimism
            assert np.all(np.abs(error) < 4 * GAMMA * tau / math.sqrt(2000))


def test_draw_targets_reach_the_torso_loss():
    """targets=draw: the TD loss bootstraps from the head drawn at the last refit;
    draw-head and mean from the posterior mean."""
    batch = chain_batch(2, 1)
    belief = posterior([[0.5, 0.8]], [[0.1, 0.3]])
    drawn = jnp.array([[0.2, -1.5]])
    losses = {}
    for targets in ("mean", "draw-head", "draw"):
        agent = head_agent("ipblr", 2, 1, targets=targets)
        state = BLRState({}, {}, belief, jnp.float32(BETA))
        if targets == "draw":
            state = state._replace(target_draw=drawn)
        hp = blr_hparams(gamma=GAMMA)
        losses[targets] = float(agent.td_loss({}, state, hp, batch, jax.random.key(0)))
    obs, next_obs = np.asarray(batch.obs), np.asarray(batch.next_obs)
    terminal = np.asarray(batch.terminated)
    q = obs @ np.array([0.5, 0.8])
    for targets, head in (("mean", [0.5, 0.8]), ("draw", [0.2, -1.5])):
        target = np.asarray(batch.reward) + GAMMA * ~terminal * (next_obs @ head)
        assert losses[targets] == pytest.approx(np.mean((target - q) ** 2), rel=1e-6)
    assert losses["draw-head"] == losses["mean"]


def test_the_hyperprior_bounds_beta_and_reports_the_bound():
    """Exact-fit data (the mean's targets of a chain whose values are the truth):
    without the hyperprior beta runs to beta_max; with nu pseudo-rows of s0^2 it
    stays under (M + nu - 2) / (nu s0^2), the metric beside it; nu = 0 is the
    default, bit for bit."""
    agent = head_agent("ipblr", 3, 1)
    truth = [[GAMMA**2, GAMMA, 1.0]]
    state = BLRState({}, {}, posterior(truth, [[1.0] * 3]), jnp.float32(1.0))
    batch = chain_batch(3, 1)
    rows = 3 * ROWS
    keys = jax.random.split(jax.random.key(0), 1)
    base = blr_hparams(gamma=GAMMA, sigma=1.0, beta=1.0)
    _, default = refits(agent, state, batch, keys, base)
    _, off = refits(agent, state, batch, keys, with_head(base, beta_prior_nu=0.0))
    for name in default._fields:
        np.testing.assert_array_equal(getattr(default, name), getattr(off, name), name)
    assert np.isinf(default.beta_bound).all()
    assert float(default.beta[0]) > 1e5  # the collapse the hyperprior is for
    for nu, s0 in ((10.0, 0.1), (100.0, 0.01)):
        hp = with_head(base, beta_prior_nu=nu, beta_prior_s0=s0)
        _, metrics = refits(agent, state, batch, keys, hp)
        bound = (rows + nu - 2) / (nu * s0**2)
        assert float(metrics.beta_bound[0]) == pytest.approx(bound, rel=1e-6)
        assert float(metrics.beta[0]) <= bound * (1 + 1e-5)
        assert float(metrics.beta[0]) > 0.5 * bound  # an exact fit: near the bound


@pytest.mark.parametrize(
    "words, message",
    [
        ({"agent": "dqn", "targets": "draw"}, "targets does not apply to agent dqn"),
        ({"agent": "noisynet", "targets": "draw"}, "targets does not apply"),
        ({"agent": "bootdqn", "targets": "draw-head"}, "targets does not apply"),
        ({"agent": "ipblr", "targets": "sample"}, "targets must be one of mean, draw"),
    ],
)
def test_targets_bad_input(words, message):
    with pytest.raises(ValueError, match=message):
        make_config("CartPole", **words)


def test_beta_prior_bad_input():
    for agent in ("ipblr", "bdqn"):
        with pytest.raises(ValueError, match="beta_prior_nu must be >= 0"):
            blr_hparams(agent, beta_prior_nu=-1.0).validate()
        with pytest.raises(ValueError, match="beta_prior_s0 must be > 0"):
            blr_hparams(agent, beta_prior_s0=0.0).validate()
    for agent in ("dqn", "noisynet", "bootdqn"):  # the hyperprior is the head's
        with pytest.raises(
            ValueError, match=f"beta_prior_nu does not apply to agent {agent}"
        ):
            default_hparams(agent, beta_prior_nu=10.0)


# ------------------------------------------------------------- in the training loop

from test_train import PROBE, PROBE_OWN, point_state, run_tiny, tiny  # noqa: E402

from ipblr_jax import agents  # noqa: E402
from ipblr_jax.harness.runner import Run, RunSpec  # noqa: E402


def test_both_options_resume_bit_exact_and_change_the_run():
    """ipblr with draw targets and the hyperprior (and the episode's draw): a run
    restored after one chunk ends bitwise equal to the uninterrupted one (the
    drawn head is saved), without reusing a key; the options change the run, and
    the bound is logged."""
    static = tiny(agent="ipblr", draw="episode", feature_dim=4, targets="draw")
    hp = (blr_hparams(beta_prior_nu=10.0, beta_prior_s0=0.3),)
    spec = RunSpec(static, hp, seeds=2, steps=320, eval_every=10**9, chunk_blocks=1)
    with jax.debug_key_reuse(True):
        whole = Run(spec)
        whole.run()
    part = Run(spec)
    part.start()
    part.run_chunk()
    assert not part.finished
    assert any("target_draw" in name for name in part.snapshot())
    resumed = Run(spec)
    resumed.restore(part.snapshot())
    resumed.run()
    a, b = whole.metrics(), resumed.metrics()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    np.testing.assert_allclose(
        a["beta_bound"], (static.options.blr_size + 10 - 2) / (10 * 0.3**2), rtol=1e-6
    )
    assert np.all(a["beta"] <= a["beta_bound"] * (1 + 1e-5))
    plain = run_tiny(tiny(agent="ipblr", draw="episode", feature_dim=4)).metrics()
    assert not np.array_equal(plain["beta"], a["beta"])
    assert np.all(np.isinf(plain["beta_bound"]))


def test_probe_two_step_learns_its_q_with_draw_targets():
    """The closed-form Q (gamma, 1) is still where the whole agent comes to rest
    with the torso and the head bootstrapping from draws, but as a distribution
    over seeds, not on every seed: one draw per refit, read through target features
    that have moved off the data's span, lands where the prior's spread is, and a
    seed sits away from the truth for a while (22 to 25% of seeds off by more than
    0.05 after 1,000 episodes, 16 to 64 seeds, one Intel Xeon). So at least half of
    48 seeds end within 0.05 of Q everywhere (the binomial tail below half is 1e-3
    at a rate of 0.7, 5e-6 at the 0.78 measured on 64), and the median over seeds
    is within 0.02."""
    own = PROBE_OWN["ipblr"]
    static = make_config("Probe-TwoStep", "ipblr", targets="draw", **PROBE, **own)
    hp = blr_hparams(lr=3e-3, gamma=GAMMA)
    seeds = 48
    run = run_tiny(static, (hp,), seeds=seeds, steps=2000)  # 1,000 episodes
    agent = agents.make_agent(static, 2)
    truth = np.array([[GAMMA, GAMMA], [1.0, 1.0]])
    q = np.stack(
        [agent.greedy_q(point_state(run, p).agent, jnp.eye(2)) for p in range(seeds)]
    )  # [seeds, S, A]
    near = np.abs(q - truth).max(axis=(1, 2)) < 0.05
    assert near.sum() >= seeds // 2, np.round(q[~near], 3)
    np.testing.assert_allclose(np.median(q, axis=0), truth, atol=0.02)


# ------------------------------------------------------------- the DeepSea figures

import shutil  # noqa: E402
from pathlib import Path  # noqa: E402

# The experiments' modules (experiments.deepsea.deep, deep_report) are imported in the
# tests that use them, so that the library's tests above import without them.
FIXTURE = Path(__file__).resolve().parent / "fixtures" / "deepsea"


def test_pilot_cells_hold_the_draw_and_the_mapping_per_seed():
    from experiments.deepsea import deep as deepsea_deep

    cells = {c.name: set(c.words) for c in deepsea_deep.resolved("pilot", FIXTURE)}
    assert list(cells) == [
        "N10-ipblr-draw",
        "N10-ipblr-draw-head",
        "N14-ipblr-draw",
        "N14-ipblr-draw-head",
        "N10-ipblr-hyperprior",
        "N10-bdqn-hyperprior",
    ]
    for name, words in cells.items():
        assert {"draw=episode", "mapping=seed", "seeds=3", "seed=0"} <= words, name
    assert "targets=draw-head" in cells["N14-ipblr-draw-head"]
    for agent in ("ipblr", "bdqn"):
        words = cells[f"N10-{agent}-hyperprior"]
        assert {"beta_prior_nu=[10,100,1000,10000]", "beta_prior_s0=0.1"} <= words
        assert ("beta_rule=paper" in words) == (agent == "bdqn")


def fake_times(monkeypatch, times: dict[str, list]):
    """seed_learning_times of the folder named ``<cell>``: the given times (a
    folder not given has not finished)."""
    from experiments.deepsea import deep as deepsea_deep

    def read(out):
        if out.name not in times:
            raise FileNotFoundError(out)
        return [
            {"learning_times": times[out.name], "hparams": {"beta_prior_nu": 100.0}}
        ]

    monkeypatch.setattr(deepsea_deep, "seed_learning_times", read)


def test_the_pilot_picks_the_sooner_variant_and_draw_on_a_tie(monkeypatch):
    from experiments.deepsea import deep as deepsea_deep

    never = [None] * 3
    times = {
        "N10-ipblr-draw": [50, 60, 70],
        "N10-ipblr-draw-head": [40, 50, 60],
        "N14-ipblr-draw": never,
        "N14-ipblr-draw-head": never,
    }
    fake_times(monkeypatch, times)
    assert deepsea_deep.pilot_choice(FIXTURE) == "draw-head"
    times["N10-ipblr-draw-head"] = times["N10-ipblr-draw"]
    assert deepsea_deep.pilot_choice(FIXTURE) == "draw"


def test_deep_cells_are_the_two_by_two_of_the_options(monkeypatch):
    from experiments.deepsea import deep as deepsea_deep

    fake_times(monkeypatch, _pilot_draw_wins())
    cells = {c.name: set(c.words) for c in deepsea_deep.resolved("deep", FIXTURE)}
    series = ("", "-hyperprior", "-targets", "-both")
    assert list(cells) == [
        f"N{n}-{a}{s}"
        for n in (10, 14, 20, 30)
        for a in ("ipblr", "bdqn")
        for s in series
    ]
    prior = {"beta_prior_nu=100", "beta_prior_s0=0.1"}
    for n in (10, 14, 20, 30):
        for agent, extra in (("ipblr", set()), ("bdqn", {"beta_rule=paper"})):
            base = cells[f"N{n}-{agent}"]
            assert {
                "draw=episode",
                "mapping=seed",
                "seeds=10",
            } <= base
            assert cells[f"N{n}-{agent}-hyperprior"] - base == prior | extra
            assert cells[f"N{n}-{agent}-targets"] - base == {"targets=draw"}
            assert cells[f"N{n}-{agent}-both"] - base == prior | extra | {
                "targets=draw"
            }


def _pilot_draw_wins() -> dict[str, list]:
    return {
        "N10-ipblr-draw": [10, 10, 10],
        "N10-ipblr-draw-head": [20, 20, 20],
        "N14-ipblr-draw": [None] * 3,
        "N14-ipblr-draw-head": [None] * 3,
        "N10-ipblr-hyperprior": [5, 5, 5],
        "N10-bdqn-hyperprior": [5, 5, 5],
    }


def test_the_best_variant_solves_most_seeds_at_n20_then_is_sooner(monkeypatch):
    from experiments.deepsea import deep as deepsea_deep

    never = [None] * 10
    times = {
        "N20-ipblr-hyperprior": [100] + [None] * 9,
        "N20-ipblr-targets": [900, 900] + [None] * 8,
        "N20-ipblr-both": [100, 100] + [None] * 8,
        "N14-ipblr-hyperprior": [10] * 10,
        "N14-ipblr-targets": [10] * 10,
        "N14-ipblr-both": never,
    }
    fake_times(monkeypatch, times)
    # the most seeds solved at N = 20 first; then the sooner at N = 20
    assert deepsea_deep.best_variant(FIXTURE) == "-both"
    times["N20-ipblr-both"] = times["N20-ipblr-targets"]
    # tied at N = 20: the sooner at N = 14
    assert deepsea_deep.best_variant(FIXTURE) == "-targets"
    times["N14-ipblr-both"] = times["N14-ipblr-targets"]
    assert deepsea_deep.best_variant(FIXTURE) == "-targets"  # SERIES' order
    del times["N14-ipblr-both"]
    with pytest.raises(ValueError, match="N14-ipblr-both"):
        deepsea_deep.best_variant(FIXTURE)


def test_deep_runs_its_large_cells_in_parts(monkeypatch, tmp_path, capsys):
    from experiments import deepsea

    root = tmp_path / "deepsea"
    shutil.copytree(FIXTURE, root)
    fake_times(monkeypatch, _pilot_draw_wins())
    words = ["deep", f"root={root}", "cells=[N30-*]", "dry_run=true"]
    assert deepsea.main(words) == 0
    names = [
        line.split("out=")[-1].rsplit("/", 1)[-1]
        for line in capsys.readouterr().out.splitlines()
    ]
    series = ("", "-hyperprior", "-targets", "-both")
    assert names == [
        f"N30-{a}{s}-seeds{seeds}"
        for a in ("ipblr", "bdqn")
        for s in series
        for seeds in ("0-4", "5-9")
    ]


def test_a_checkpoint_from_before_the_bound_reads_it_as_nan():
    """History saved without ``beta_bound`` (checkpoints made before it): NaN for
    the blocks it holds, the other metrics as saved."""
    from ipblr_jax.agents.blr_head import HeadMetrics
    from ipblr_jax.harness.history import History

    old = History(2)
    old.block_step = [100, 200]
    old.loss = [np.ones((2, 2), np.float32)]
    old.head = {n: [np.full((2, 2), 3.0, np.float32)] for n in HeadMetrics._fields}
    data = old.arrays()
    del data["beta_bound"]
    restored = History.from_arrays(2, data, HeadMetrics._fields).arrays()
    assert np.isnan(restored["beta_bound"]).all() and restored["beta_bound"].shape == (
        2,
        2,
    )
    np.testing.assert_array_equal(restored["beta"], data["beta"])


def test_the_deep_verdict_reads_reach_and_goal_from_the_cells(monkeypatch):
    from experiments.deepsea import deep_report

    def cell(times):
        return {"times": times, "budget": 10_000}

    never = [None] * 10
    cells = {
        ("ipblr", "", 10): cell(never),
        ("ipblr", "", 20): cell(never),
        ("ipblr", "-targets", 10): cell([100] * 10),
        ("ipblr", "-targets", 20): cell([200] * 5 + [None] * 5),  # half: the goal
        ("bdqn", "", 10): cell([5000] * 10),
        ("bdqn", "-both", 10): cell([5000] * 10),
        ("bdqn", "-both", 20): cell([200] * 4 + [None] * 6),  # short of half
    }
    monkeypatch.setattr(deep_report, "deep_cells", lambda root: cells)
    lines = deep_report.deep_lines(FIXTURE)
    rows = [line for line in lines if line.startswith(("| ipblr", "| bdqn"))]
    assert [r.split(" | ")[1:3] for r in rows] == [
        ["+ draw targets", "10"],
        ["+ draw targets", "20"],
        ["+ both", "10"],  # bdqn as is has not run at N = 20: no pair there
    ]
    assert rows[0].endswith("| 1.00 [1.00, 1.00] | better |")
    assert rows[2].endswith("| 0.50 [0.50, 0.50] | tie |")  # the same times
    verdict = next(i for i, line in enumerate(lines) if line.startswith("- "))
    assert lines[verdict - 2] == rows[-1] and lines[verdict - 1] == ""
    lines = ["", *lines[verdict:]]
    # N = 10: all ten seeds against none, so sooner there; N = 20 cannot go the other
    # way (5 solved against none)
    assert lines[1].startswith(
        "- **ipblr + draw targets, against as is: it learns sooner ("
    )
    assert "in 0 more neither solves" in lines[1]
    assert lines[2] == (
        "- ipblr, the largest size at least half its seeds solve: as is none; "
        "+ draw targets N = 20."
    )
    assert lines[3].startswith(
        "- **bdqn + both, against as is: no measurable difference"
    )
    assert lines[4] == (
        "- bdqn, the largest size at least half its seeds solve: as is N = 10; "
        "+ both N = 10."
    )
    assert lines[5] == (
        "- **The goal (a BLR agent solving N = 20 on at least half its seeds): met by "
        "ipblr + draw targets.**"
    )
    assert len(lines) == 6  # no line for a series that has not run
    del cells[("ipblr", "-targets", 20)]
    assert deep_report.goal_lines(cells)[0].endswith("not met by any series run.**")
