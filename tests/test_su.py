"""su (Successor Uncertainties) against known answers:

* with one-hot ``(s, a)`` features held fixed and a fixed policy on a small tabular
  MDP, the successor features that su's TD loss learns are ``(I - gamma P_pi)^-1``;
* with frozen features, su's regression after one rank-one update per env step is the
  float64 conjugate posterior of every row at once (and the library's batch update);
* the spread of ``psi^T w~`` over many of su's draws is ``psi^T Sigma psi``;
* the bootstrap policy's frequencies are the closed-form argmax probabilities;
* su learns the probes' closed-form Q;
* the draw of ``w`` is bit-equal for a whole episode and changes at the next.
"""

from __future__ import annotations

import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import reference
from scipy.stats import norm
from test_behaviour import (
    PROBE,
    PROBE_GAMMA,
    PROBE_STEPS,
    build_agent,
    point_agent,
    static_config,
    train,
)

from ipblr_jax import FullCovariancePrior, blr_update, posterior_covariance
from ipblr_jax.agents import Batch
from ipblr_jax.agents.su import bootstrap_policy, successor_td_loss
from ipblr_jax.config import default_hparams
from ipblr_jax.train import Setup, init_state, train_step, warmup

# ------------------------------------------------------------- successor features
#
# A deterministic MDP: 3 states, 2 actions, next(s, a) below, (2, 1) terminal; a fixed
# stochastic policy pi. With one-hot features phi(s, a) = e_(s, a) the successor
# features solve psi = e + gamma P_pi psi, P_pi[(s, a), (s', a')] = 1[s' = next(s, a)]
# pi(a' | s') (0 after a terminal step): Psi = (I - gamma P_pi)^-1.
NEXT = np.array([[1, 2], [0, 2], [1, 0]])
TERMINAL = np.array([[False, False], [False, False], [False, True]])
PI = np.array([[0.3, 0.7], [0.5, 0.5], [0.9, 0.1]])
SF_GAMMA = 0.9


def successor_truth() -> np.ndarray:
    """``(I - gamma P_pi)^-1`` in float64, rows and columns ``(s, a)``."""
    states, actions = PI.shape
    p_pi = np.zeros((states * actions, states * actions))
    for s in range(states):
        for a in range(actions):
            if not TERMINAL[s, a]:
                nxt = NEXT[s, a]
                p_pi[s * actions + a, nxt * actions : nxt * actions + actions] = PI[nxt]
    return np.linalg.inv(np.eye(states * actions) - SF_GAMMA * p_pi)


def test_successor_features_reach_the_inverse():
    """Semi-gradient descent on su's successor TD loss (Huber) from psi = 0, the
    targets from the current psi, every (s, a) row in each step: psi reaches
    ``(I - gamma P_pi)^-1`` within atol 1e-4 (entries up to 6; the iteration contracts
    by 0.95 a step, 1,500 steps)."""
    states, actions = PI.shape
    dim = states * actions
    phi = jnp.eye(dim)  # row (s, a): e_(s, a)
    next_state = NEXT.reshape(-1)
    policy = jnp.asarray(PI[next_state], jnp.float32)  # [SA, A]
    terminated = jnp.asarray(TERMINAL.reshape(-1))
    lr = 0.5 * dim * dim  # the Huber mean's 1 / (N D), and a half step

    def loss(table, target):
        psi_next = target.reshape(states, actions, dim)[next_state]  # [SA, A, D]
        return successor_td_loss(table, phi, psi_next, policy, terminated, SF_GAMMA)

    def step(_, table):
        return table - lr * jax.grad(loss)(table, table)

    table = jax.jit(lambda t: jax.lax.fori_loop(0, 1500, step, t))(
        jnp.zeros((dim, dim))
    )
    np.testing.assert_allclose(table, successor_truth(), atol=1e-4)


def test_bootstrap_policy_frequencies():
    """Two actions, ``q = (0.3, 0)``, spreads ``(0.2, 0.4)``: the frequency of action
    0 over 20 draws, averaged over 20,000 rows, is ``Phi(0.3 / sqrt(0.2^2 + 0.4^2))``
    within 0.01 (its standard error is 0.0008); with no spread it is greedy, exactly."""
    rows = 20_000
    q = jnp.tile(jnp.array([0.3, 0.0]), (rows, 1))
    spread = jnp.tile(jnp.array([0.2, 0.4]), (rows, 1))
    policy = bootstrap_policy(jax.random.key(0), q, spread, 20)
    np.testing.assert_allclose(policy.sum(-1), 1.0, atol=1e-6)
    expected = norm.cdf(0.3 / np.hypot(0.2, 0.4))
    assert float(policy[:, 0].mean()) == pytest.approx(expected, abs=0.01)
    greedy = bootstrap_policy(jax.random.key(1), q, 0 * spread, 20)
    np.testing.assert_array_equal(greedy, np.tile([1.0, 0.0], (rows, 1)))


# ------------------------------------------------------------------- regression

OBS_DIM, ROWS = 4, 40
PRECISION, NOISE_VAR = 2.0, 0.5  # apart from 1, and from each other's inverse


def su_agent(**options):
    return build_agent(static_config("su", **options))


def su_hparams(**changes):
    values = dict(prior_precision=PRECISION, noise_variance=NOISE_VAR, **changes)
    return default_hparams("su", **values).as_arrays()


def random_rows(rng, rows: int = ROWS) -> Batch:
    return Batch(
        obs=jnp.asarray(rng.normal(size=(rows, OBS_DIM)), jnp.float32),
        action=jnp.asarray(rng.integers(0, 2, rows), jnp.int32),
        reward=jnp.asarray(rng.normal(size=rows), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(rows, OBS_DIM)), jnp.float32),
        terminated=jnp.zeros(rows, bool),
    )


def observe_all(agent, hp, state, rows: Batch, done):
    """su's per-step update over ``rows``, one at a time, as the loop runs it."""

    def body(carry, inputs):
        state, key = carry
        row, finished = inputs
        state, key = agent.observe(state, hp, key, row, finished)
        return (state, key), None

    (state, _), _ = jax.lax.scan(body, (state, jax.random.key(5)), (rows, done))
    return state


def visited_features(agent, state, rows: Batch) -> np.ndarray:
    """float64: ``phi(s_i, a_i) [M, D]`` of the state's (frozen) params."""
    phi = agent.module.apply(state.params["net"], rows.obs)[0]  # [M, A, D]
    return np.asarray(phi, np.float64)[np.arange(len(rows.action)), rows.action]


@pytest.mark.parametrize("prior", ["informative", "zero"])
def test_regression_is_the_conjugate_posterior(prior, rng):
    """Forty env steps with the features frozen (no learning step): su's posterior is
    the float64 conjugate one of the rewards on phi(s_i, a_i) (one regression, every
    action), prior ``N(0, I / prior_precision)``, noise variance ``noise_variance``
    (covariance atol 1e-5). informative: its mean too (atol 1e-4), and the library's
    one batch update (``FullCovariancePrior``) on all the rows; zero: the mean is the
    last row's posterior under ``N(0, Sigma_39)``."""
    agent, hp = su_agent(prior=prior), su_hparams()
    state = agent.init(jax.random.key(0), OBS_DIM, hp)
    rows = random_rows(rng)
    done = jnp.asarray(rng.random(ROWS) < 0.2)
    final = jax.jit(lambda s, r, d: observe_all(agent, hp, s, r, d))(state, rows, done)
    phi, reward = visited_features(agent, state, rows), np.asarray(rows.reward)
    prior_cov = np.eye(phi.shape[1]) / PRECISION
    zeros = np.zeros(phi.shape[1])
    expected = reference.posterior_full(phi, reward, zeros, prior_cov, 1 / NOISE_VAR)
    np.testing.assert_allclose(
        posterior_covariance(final.posterior), expected.cov, atol=1e-5
    )
    if prior == "informative":
        np.testing.assert_allclose(final.posterior.mean, expected.mean, atol=1e-4)
        batch = blr_update(
            phi.astype(np.float32),
            reward,
            FullCovariancePrior(zeros, prior_cov),
            1 / NOISE_VAR,
        )
        np.testing.assert_allclose(final.posterior.mean, batch.mean, atol=1e-4)
        return
    before = reference.posterior_full(
        phi[:-1], reward[:-1], zeros, prior_cov, 1 / NOISE_VAR
    )
    last = reference.posterior_full(
        phi[-1:], reward[-1:], zeros, before.cov, 1 / NOISE_VAR
    )
    np.testing.assert_allclose(final.posterior.mean, last.mean, atol=1e-5)


def test_draws_spread_as_psi_sigma_psi(rng):
    """4,000 draws of w~ made as su makes them at an episode's end (after 40 rows):
    ``psi(s, a)^T w~`` has mean ``psi^T w`` (SGD's w, 0 at init; within 4.5 standard
    errors) and variance ``psi^T Sigma psi`` (the float64 posterior; rtol 0.1, 4.5
    standard errors of a variance from 4,000 draws)."""
    agent, hp = su_agent(), su_hparams()
    state = agent.init(jax.random.key(0), OBS_DIM, hp)
    rows = random_rows(rng, ROWS + 1)
    done = jnp.zeros(ROWS, bool)
    head = jax.tree.map(lambda x: x[:ROWS], rows)
    state = observe_all(agent, hp, state, head, done)
    last = jax.tree.map(lambda x: x[ROWS], rows)

    def draw(key):
        return agent.observe(state, hp, key, last, jnp.bool_(True))[0].draw

    draws = jax.jit(jax.vmap(draw))(jax.random.split(jax.random.key(1), 4000))
    psi = np.asarray(agent.psi(state.params, rows.obs[0]), np.float64)[1]  # [D]
    values = np.asarray(draws, np.float64) @ psi
    phi, reward = visited_features(agent, state, rows), np.asarray(rows.reward)
    dim = phi.shape[1]
    cov = reference.posterior_full(
        phi, reward, np.zeros(dim), np.eye(dim) / PRECISION, 1 / NOISE_VAR
    ).cov
    variance = psi @ cov @ psi
    assert abs(values.mean()) < 4.5 * np.sqrt(variance / len(values))
    assert values.var() == pytest.approx(variance, rel=0.1)


# ----------------------------------------------------------------------- probes


@pytest.mark.parametrize("env_id", ["Probe-OneStep", "Probe-TwoStep"])
def test_probe_q_values(env_id):
    """su's greedy Q (``psi^T w`` with SGD's w) learns the probes' closed-form Q
    (gamma 0.9): 1 on Probe-OneStep, (0.9, 1) on Probe-TwoStep, for both actions and
    both seeds, within atol 0.05, every one of the 2,200 env steps trained."""
    static = static_config("su", env_id=env_id, **PROBE)
    hp = default_hparams("su", lr=3e-3, gamma=PROBE_GAMMA)
    run = train(static, hp, PROBE_STEPS)
    made = build_agent(static)
    length = 1 if env_id == "Probe-OneStep" else 2
    truth = PROBE_GAMMA ** (length - 1 - np.arange(length))
    for point in range(run.spec.num_points):
        state, steps = point_agent(run, point)
        assert steps == PROBE_STEPS
        q = made.greedy_q(state, jnp.eye(length))
        np.testing.assert_allclose(q, np.repeat(truth[:, None], 2, 1), atol=0.05)


# ------------------------------------------------------------------ held draw


@pytest.fixture(scope="module")
def trajectory():
    """``run(seed) -> (draws [T, D], done [T], w [T, D])``: 120 learning steps of su
    on DeepSea (N = 4: 4-step episodes) after the warm-up; ``draws[t]`` is the draw
    that acted at step t, ``w[t]`` SGD's w after it; traced with JAX's key-reuse
    check on."""
    static = static_config("su", env_id="DeepSea", size=4)
    setup, hp = Setup.make(static), default_hparams("su").as_arrays()

    @jax.jit
    def run(key):
        state = init_state(setup, hp, key)
        state, _ = warmup(setup, hp, state)

        def body(state, _):
            draw = state.agent.draw
            state, metrics = train_step(setup, hp, state, learn=True)
            return state, (draw, metrics.done, state.agent.params["w"])

        return jax.lax.scan(body, state, length=120)[1]

    def call(seed: int):
        with jax.debug_key_reuse(True):  # and no key is used twice
            return jax.tree.map(np.asarray, run(jax.random.key(seed)))

    return call


def test_the_draw_is_held_for_the_episode(trajectory):
    """Within an episode the draw is bit-equal at every step, while SGD's w (its
    mean) moves at every step; after each episode's end it is a new one."""
    draws, done, w = trajectory(0)
    assert done.sum() >= 20
    for t in range(len(done) - 1):
        same = np.array_equal(draws[t + 1], draws[t])
        assert same != bool(done[t]), t
        assert not np.array_equal(w[t + 1], w[t]), t


def test_seeds_decide_the_run(trajectory):
    """The same seed gives the same run bit for bit; another seed another run."""
    one, again, other = trajectory(0), trajectory(0), trajectory(1)
    for a, b in zip(one, again, strict=True):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(one[0], other[0])


# --------------------------------------------------------------- the command line


def test_the_command_runs_su_and_load_agents_reads_it(tmp_path):
    """``experiments.run env=DeepSea agent=su`` (tiny sizes, 2 seeds): the folder's
    checkpoint gives each seed's su state back (``load_agents``): greedy on
    ``psi^T w`` (SGD's mean), exploring on ``psi^T w~`` (the held draw, whatever the
    key), and the two seeds are different agents. The env is stochastic DeepSea: the
    folder holds bsuite's flags per episode, checked whole, and the summary each
    seed's treasure rate; a folder without them is damaged."""
    from experiments.command import folder
    from experiments.command import run as run_cli
    from experiments.command.records import read_json
    from experiments.command.trained import load_agents

    out = tmp_path / "su"
    words = ["env=DeepSea", "size=4", "agent=su", "hidden=8", "feature_dim=4"]
    words += ["buffer_size=256", "batch_size=8", "warmup=32", "steps=2200"]
    words += ["seeds=2", "eval_episodes=1", "stochastic=true", "solve_return=0.5"]
    assert run_cli.main([*words, f"out={out}"]) == 0
    metrics = dict(np.load(out / "metrics.npz"))
    bad, treasure = metrics["episode_bad"], metrics["episode_treasure"]
    assert bad.shape == treasure.shape == metrics["episode_return"].shape
    assert not np.any(bad & treasure) and bad.dtype == bool
    per_seed = read_json(out / "summary.json")["points"][0]["per_seed"]
    assert len(per_seed["final_treasure"]) == len(per_seed["learning_time"]) == 2
    assert all(0 <= v <= 1 for v in per_seed["final_treasure"])
    folder.check_whole(out)
    damaged = tmp_path / "damaged"
    shutil.copytree(out, damaged)
    del metrics["episode_treasure"]
    np.savez(damaged / "metrics.npz", **metrics)
    with pytest.raises(ValueError, match="episode_treasure is not an array"):
        folder.check_whole(damaged)
    loaded = load_agents(out)
    assert [a.seed_index for a in loaded] == [0, 1]
    obs = jnp.eye(16)[:3]
    for trained in loaded:
        state, agent = trained.state, trained.agent
        psi = agent.psi(state.params, obs)  # [3, A, D]
        q = np.asarray(trained.q_values(obs))
        np.testing.assert_allclose(q, psi @ state.params["w"], rtol=1e-6)
        np.testing.assert_array_equal(trained.greedy(obs), q.argmax(-1))
        held = int(jnp.argmax(psi[0] @ state.draw))
        acts = {int(trained.explore(jax.random.key(k), obs[0])) for k in range(5)}
        assert acts == {held}
    assert not np.array_equal(loaded[0].state.draw, loaded[1].state.draw)


def test_mean_posterior_uses_the_regressions_mean(rng):
    """``mean=posterior``: no SGD weights; Q and the draw's centre are the
    regression's posterior mean (after 40 rows, away from 0); the losses give the
    networks finite gradients and the mean none (it is no parameter)."""
    agent, hp = su_agent(mean="posterior"), su_hparams()
    state = agent.init(jax.random.key(0), OBS_DIM, hp)
    assert set(state.params) == {"net"}
    rows = random_rows(rng)
    state = observe_all(agent, hp, state, rows, jnp.zeros(ROWS, bool))
    assert float(jnp.abs(state.posterior.mean).max()) > 0.01
    psi = agent.psi(state.params, rows.obs)
    q = agent.greedy_q(state, rows.obs)
    np.testing.assert_allclose(q, psi @ state.posterior.mean, rtol=1e-6)
    centres = jax.vmap(lambda k: agent.draw_w(k, state.params, state.posterior))(
        jax.random.split(jax.random.key(2), 2000)
    )
    spread = np.sqrt(np.diag(posterior_covariance(state.posterior)))
    error = np.abs(np.mean(centres, 0) - state.posterior.mean)
    assert np.all(error < 4.5 * spread / np.sqrt(2000))
    loss, grads = jax.value_and_grad(agent.td_loss)(
        state.params, state, hp, rows, jax.random.key(3)
    )
    assert np.isfinite(float(loss))
    assert all(np.all(np.isfinite(g)) for g in jax.tree.leaves(grads))


def test_sgd_steps_takes_that_many_adam_steps_a_step():
    """``sgd_steps=3``: after 5 learning steps Adam has counted 15 updates (and 5
    with the default of 1), and the options reject 0 in one line."""
    counts = {}
    for steps in (1, 3):
        static = static_config("su", env_id="DeepSea", size=4, sgd_steps=steps)
        setup, hp = Setup.make(static), default_hparams("su").as_arrays()

        @jax.jit
        def run(key, setup=setup, hp=hp):
            state, _ = warmup(setup, hp, init_state(setup, hp, key))

            def body(state, _):
                return train_step(setup, hp, state, learn=True)[0], None

            return jax.lax.scan(body, state, length=5)[0].opt_state

        leaves = jax.tree.leaves(run(jax.random.key(0)))
        counts[steps] = {int(x) for x in leaves if jnp.issubdtype(x.dtype, jnp.integer)}
    assert counts == {1: {5}, 3: {15}}
    with pytest.raises(ValueError, match="sgd_steps must be an integer >= 1, got 0"):
        static_config("su", sgd_steps=0)
