"""su's options for the authors' protocol
(``DavidJanz/successor_uncertainties_tabular``) against known answers:

* ``psi=table`` starts at 1 everywhere, takes the index and the float one-hot row
  alike, and Adam leaves a state that no minibatch row visits bit for bit;
* ``ties=random`` splits exact ties evenly (binomial tolerance) in the argmax, the
  action, the greedy action and the bootstrap policy; ``ties=first`` takes the first;
* ``target_net=online``: the loss and its gradient are those of the copied targets set
  to the online params, and nothing is copied;
* ``schedule=episode`` in the real loop: exactly K Adam steps an episode at its start,
  none within it, and the episode's draw after them;
* ``phi_init=authors``: ``|Xavier normal|`` kernels and PyTorch's biases;
* the refusals, each one line naming the option; the defaults are the old path.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ipblr_jax import agents, replay
from ipblr_jax.agents import Batch, Step
from ipblr_jax.agents import su as su_module
from ipblr_jax.agents.su import argmax, bootstrap_policy
from ipblr_jax.config import default_hparams, make_config, make_run_config
from ipblr_jax.train import (
    Setup,
    chunk,
    init_state,
    refit_step,
    train_step,
    warmup,
)

SIZE = 4  # DeepSea N: W = 16 cells, episodes of 4 steps
CELLS = SIZE * SIZE
DRAWS = 10_000
# Each count of an action taken with probability p in DRAWS fair draws lies within 5
# binomial standard deviations, sqrt(DRAWS p (1 - p)), of DRAWS p (a false alarm
# about once in 1.7 million).
SIGMAS = 5


def tiny(env: str = "DeepSea", **options):
    """A tiny su config (DeepSea of SIZE unless ``env`` is another)."""
    values = dict(hidden=4, feature_dim=3, batch_size=4, buffer_size=64, warmup=8)
    if env == "DeepSea":
        values["size"] = SIZE
    return make_config(env, "su", eval_episodes=1, **{**values, **options})


def hparams():
    return default_hparams("su").as_arrays()


def fresh(static, seed: int = 0):
    """``(agent, state)``: su of ``static`` and its initial state."""
    agent = agents.make_agent(static, 2)
    obs_dim = CELLS if static.env_id == "DeepSea-bsuite" else 4
    return agent, agent.init(jax.random.key(seed), obs_dim, hparams())


def rows_at(cells, actions, next_cells, terminated=None) -> Batch:
    """DeepSea rows held as the programme holds them: int32 cell indices."""
    n = len(cells)
    return Batch(
        obs=jnp.asarray(cells, jnp.int32),
        action=jnp.asarray(actions, jnp.int32),
        reward=jnp.linspace(-1.0, 1.0, n),
        next_obs=jnp.asarray(next_cells, jnp.int32),
        terminated=jnp.zeros(n, bool) if terminated is None else terminated,
    )


def buffer_step(rows: Batch, seed: int = 0) -> Step:
    """A Step whose buffer is ``rows`` (all filled), for ``Agent.adam_steps``."""
    keys = jax.random.split(jax.random.key(seed), 3)
    return Step(
        transition=jax.tree.map(lambda x: x[0], rows),
        done=jnp.asarray(True),
        step=jnp.asarray(len(rows.action), jnp.int32),
        buffer=rows,
        filled=jnp.asarray(len(rows.action), jnp.int32),
        key_act=keys[0],
        key_batch=keys[1],
        key_loss=keys[2],
    )


def within_binomial(count: int, draws: int, p: float) -> bool:
    return abs(count - draws * p) <= SIGMAS * np.sqrt(draws * p * (1 - p))


# ---------------------------------------------------------------------------- psi


def test_table_psi_starts_at_one_and_reads_index_and_row_alike():
    """Every entry of the table, at every cell and action, is 1; the int32 index and
    the float one-hot row give the same ``[A, D]`` bit for bit, and the all-zeros
    observation (index W) gives zeros. The MLP (the default) is not a constant."""
    agent, state = fresh(tiny(psi="table"))
    cells = jnp.arange(CELLS, dtype=jnp.int32)
    by_index = np.asarray(agent.psi(state.params, cells))
    assert by_index.shape == (CELLS, 2, 3)
    np.testing.assert_array_equal(by_index, np.ones((CELLS, 2, 3)))
    rows = jnp.eye(CELLS, dtype=jnp.float32)
    np.testing.assert_array_equal(agent.psi(state.params, rows), by_index)
    beyond = agent.psi(state.params, jnp.asarray([CELLS], jnp.int32))
    np.testing.assert_array_equal(beyond, np.zeros((1, 2, 3)))
    np.testing.assert_array_equal(
        beyond, agent.psi(state.params, jnp.zeros((1, CELLS)))
    )
    mlp_agent, mlp_state = fresh(tiny())
    assert np.ptp(np.asarray(mlp_agent.psi(mlp_state.params, cells))) > 0


def test_adam_leaves_unvisited_table_rows_bit_for_bit():
    """Three Adam steps on minibatches drawn from rows that visit cells 0 to 5 only
    (cell 5 with action 0 alone): the table's rows of cells 6 to 15, and the
    action-1 entries at cell 5, are still exactly 1, and the (cell, action) entries
    that moved are exactly those of the minibatches' rows (each drawn as
    ``adam_steps`` draws it: ``sample_minibatch`` on its split of ``key_batch``)."""
    static = tiny(psi="table")
    agent, state = fresh(static)
    hp = hparams()
    cells = np.array([0, 1, 2, 3, 4, 5, 0, 1, 2, 3, 4, 5])
    actions = np.array([0, 1, 0, 1, 0, 0, 1, 0, 1, 0, 1, 0])
    rows = rows_at(cells, actions, np.array([1, 2, 3, 4, 5, 0] * 2))
    step = buffer_step(rows)
    opt_state = agent.init_optimizer(state, hp)
    params, _, loss = jax.jit(agent.adam_steps, static_argnums=4)(
        state, opt_state, hp, step, 3
    )
    assert np.isfinite(float(loss))
    table = np.asarray(params["net"]["params"]["psi_net"]["kernel"]).reshape(
        CELLS, 2, 3
    )
    np.testing.assert_array_equal(table[6:], 1.0)
    np.testing.assert_array_equal(table[5, 1], 1.0)
    seen = set()
    for key in jax.random.split(step.key_batch, 3):
        batch = replay.sample_minibatch(rows, step.filled, key, static.batch_size)
        pairs = np.stack([batch.obs, batch.action], axis=1).tolist()
        seen |= {tuple(pair) for pair in pairs}
    pairs = [(c, a) for c in range(CELLS) for a in range(2)]
    moved = {pair for pair in pairs if np.all(table[pair] != 1)}
    kept = {pair for pair in pairs if np.all(table[pair] == 1)}
    assert len(seen) >= 4
    assert moved == seen
    assert len(moved) + len(kept) == len(pairs)


@pytest.mark.parametrize("psi", ["one_plus", "local"])
def test_the_network_psis_start_at_one_and_only_local_keeps_unvisited_cells(psi):
    """Both network psis are 1 at every cell and action before any update, as the
    table is. After three Adam steps on rows that visit cells 0 to 5 only, ``local``
    keeps ``psi = 1`` bit for bit at cells 6 to 15 (their rows had no gradient)
    and has moved visited ones; ``one_plus`` has moved unvisited cells too (its
    layers are every state's)."""
    static = tiny(psi=psi)
    agent, state = fresh(static)
    cells = jnp.arange(CELLS, dtype=jnp.int32)
    np.testing.assert_array_equal(agent.psi(state.params, cells), 1.0)
    np.testing.assert_array_equal(
        agent.psi(state.params, jnp.eye(CELLS, dtype=jnp.float32)), 1.0
    )
    hp = hparams()
    visited = np.array([0, 1, 2, 3, 4, 5] * 2)
    actions = np.array([0, 1] * 6)
    rows = rows_at(visited, actions, np.array([1, 2, 3, 4, 5, 0] * 2))
    opt_state = agent.init_optimizer(state, hp)
    params, _, _ = jax.jit(agent.adam_steps, static_argnums=4)(
        state, opt_state, hp, buffer_step(rows), 3
    )
    after = np.asarray(agent.psi(params, cells))
    assert np.any(after[:6] != 1.0)
    if psi == "local":
        np.testing.assert_array_equal(after[6:], 1.0)
    else:
        assert np.any(after[6:] != 1.0)


# --------------------------------------------------------------------------- ties


def test_random_ties_split_evenly_and_first_takes_the_first():
    """``argmax`` of ``[0.5, 2, 2, 2, -1]`` over 10,000 keys: each of the three tied
    actions within 5 binomial sds of 1/3 (about +-236 of 3,333), the others never;
    without a key always action 1; a gap of 1e-3 (100x the noise) is never
    crossed."""
    values = jnp.asarray([0.5, 2.0, 2.0, 2.0, -1.0])
    keys = jax.random.split(jax.random.key(0), DRAWS)
    picks = np.asarray(jax.jit(jax.vmap(lambda k: argmax(values, k)))(keys))
    counts = np.bincount(picks, minlength=5)
    assert counts[0] == counts[4] == 0
    for count in counts[1:4]:
        assert within_binomial(int(count), DRAWS, 1 / 3), counts
    assert int(argmax(values)) == 1
    gap = jnp.asarray([0.0, 1e-3])
    assert np.all(np.asarray(jax.vmap(lambda k: argmax(gap, k))(keys)) == 1)


def test_agent_ties_random_in_acting_greedy_and_bootstrap():
    """With the table psi every action's Q is exactly tied at every cell. Under
    ``ties=random`` su's action and its greedy action over 10,000 keys each take
    action 0 within 5 binomial sds of 5,000 (+-250); under ``ties=first`` always
    action 0. The bootstrap policy of exactly tied Q (no spread), 500 rows x 20
    draws = 10,000 argmaxes: action 0's share within the same tolerance with the
    tie key, exactly 1 without."""
    hp = hparams()
    keys = jax.random.split(jax.random.key(1), DRAWS)
    cell = jnp.asarray(5, jnp.int32)
    for ties in ("random", "first"):
        agent, state = fresh(tiny(psi="table", ties=ties))
        q = agent.psi(state.params, cell) @ state.draw
        assert q[0] == q[1]

        def both(key, agent=agent, state=state):
            act = agent.act(state, hp, jnp.asarray(0), key, cell)
            return act, agent.greedy_action(state, key, cell)

        acts, greedy = (np.asarray(x) for x in jax.jit(jax.vmap(both))(keys))
        for picks in (acts, greedy):
            zeros = int(np.sum(picks == 0))
            if ties == "random":
                assert within_binomial(zeros, DRAWS, 0.5), zeros
            else:
                assert zeros == DRAWS
    q, spread = jnp.zeros((500, 2)), jnp.zeros((500, 2))
    key, key_ties = jax.random.split(jax.random.key(2))
    policy = np.asarray(bootstrap_policy(key, q, spread, 20, key_ties))
    np.testing.assert_allclose(policy.sum(-1), 1.0, rtol=1e-6)
    assert within_binomial(round(float(policy[:, 0].sum()) * 20), DRAWS, 0.5)
    first = np.asarray(bootstrap_policy(key, q, spread, 20))
    np.testing.assert_array_equal(first, np.tile([1.0, 0.0], (500, 1)))


# ------------------------------------------------------------------------ targets


def test_online_targets_are_the_online_networks():
    """On a state whose target params are another init's, the loss and gradient with
    ``target_net=online`` equal, bit for bit, those with ``target_net=copied`` and the
    target params set to the online ones, and differ from the copied targets' as
    they stand. An episode's end copies under ``copied`` and not under ``online``."""
    online, state = fresh(tiny(target_net="online"))
    copied, other = fresh(tiny(), seed=7)
    state = state._replace(target_params=other.params)
    rows = rows_at(
        [0, 4, 5, 9, 10, 14],
        [0, 1, 1, 0, 1, 0],
        [5, 9, 10, 14, 15, 16],
        jnp.asarray([False] * 5 + [True]),
    )
    hp, key = hparams(), jax.random.key(3)

    def loss(agent, state):
        grad = jax.value_and_grad(agent.td_loss)
        return grad(state.params, state, hp, rows, key)

    got = loss(online, state)
    want = loss(copied, state._replace(target_params=state.params))
    stale = loss(copied, state)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        np.testing.assert_array_equal(a, b)
    assert float(got[0]) != float(stale[0])
    step = buffer_step(rows)._replace(done=jnp.asarray(True))
    for agent, copies in ((online, False), (copied, True)):
        opt_state = agent.init_optimizer(state, hp)
        after = agent.update(state, opt_state, hp, key, step, False)[0]
        target = jax.tree.leaves(after.target_params)
        same = [
            np.array_equal(a, b)
            for a, b in zip(target, jax.tree.leaves(other.params), strict=True)
        ]
        assert all(same) != copies


# ----------------------------------------------------------------------- schedule

K, BLOCKS = 3, 5


def adam_count(opt_state) -> int:
    """Adam's update count (every integer leaf of the optimiser state holds it)."""
    counts = {int(x) for x in jax.tree.leaves(opt_state) if x.dtype == jnp.int32}
    assert len(counts) == 1, counts
    return counts.pop()


@pytest.fixture(scope="module")
def episode_run():
    """su with ``schedule=episode`` and ``sgd_steps=K`` on DeepSea (N = 4), through
    the loop's own functions: the warm-up of 2 episodes, then BLOCKS blocks, each
    the loop's refit then N train steps, recording the state before and after each
    refit and after every step; and the final state of ``train.chunk``'s own
    BLOCKS blocks from the same warm-up state."""
    static = tiny(schedule="episode", sgd_steps=K)
    setup, hp = Setup.make(static), hparams()
    assert setup.block_steps == SIZE

    @jax.jit
    def run(key):
        state, _ = warmup(setup, hp, init_state(setup, hp, key))
        start = state

        def block(state, _):
            before = state
            state, _ = refit_step(setup, hp, state)
            refit = state

            def step(state, _):
                state, metrics = train_step(setup, hp, state, learn=True)
                return state, (state, metrics)

            state, (steps, metrics) = jax.lax.scan(step, state, length=SIZE)
            return state, (before, refit, steps, metrics)

        final, record = jax.lax.scan(block, state, length=BLOCKS)
        return start, final, record, chunk(setup, BLOCKS, hp, start)[0]

    return setup, hp, run(jax.random.key(0))


def test_episode_schedule_takes_k_adam_steps_at_each_episodes_start(episode_run):
    """Adam has counted 0 after the warm-up, and K (b + 1) after block b's refit and
    at every step of its episode; each episode ends at the block's last step; the
    params are bit-equal at every step of an episode and change at each refit; each
    step's loss is 0; ``train.chunk`` ends in the same state bit for bit."""
    _, _, (start, final, record, chunked) = episode_run
    before, refit, steps, metrics = record
    assert adam_count(start.opt_state) == 0
    done = np.asarray(metrics.done)
    np.testing.assert_array_equal(
        done, np.tile([False] * (SIZE - 1) + [True], (BLOCKS, 1))
    )
    np.testing.assert_array_equal(metrics.loss, 0.0)
    for b in range(BLOCKS):
        take = lambda tree, i=None, b=b: jax.tree.map(  # noqa: E731
            lambda x: x[b] if i is None else x[b, i], tree
        )
        assert adam_count(take(before.opt_state)) == K * b
        assert adam_count(take(refit.opt_state)) == K * (b + 1)
        params = jax.tree.leaves(take(refit.agent.params))
        moved = jax.tree.leaves(take(before.agent.params))
        assert not all(np.array_equal(a, c) for a, c in zip(params, moved, strict=True))
        for i in range(SIZE):
            assert adam_count(take(steps.opt_state, i)) == K * (b + 1)
            at_step = jax.tree.leaves(take(steps.agent.params, i))
            for a, c in zip(params, at_step, strict=True):
                np.testing.assert_array_equal(a, c)
    for a, c in zip(jax.tree.leaves(final), jax.tree.leaves(chunked), strict=True):
        if jnp.issubdtype(a.dtype, jax.dtypes.prng_key):
            a, c = jax.random.key_data(a), jax.random.key_data(c)
        np.testing.assert_array_equal(a, c)


def test_episode_schedule_draws_after_the_adam_steps(episode_run):
    """The draw is bit-equal at every step of an episode; it is set at the refit, to
    the draw of the refit's key (its fourth split of the loop's key) from the params
    after the K Adam steps and the posterior; the same key with the params before
    them gives another draw (SGD's w moved)."""
    setup, _, (_, _, record, _) = episode_run
    agent = setup.agent
    before, refit, steps, _ = record
    for b in range(BLOCKS):
        draw = np.asarray(refit.agent.draw[b])
        assert not np.array_equal(draw, before.agent.draw[b])
        for i in range(SIZE):
            np.testing.assert_array_equal(steps.agent.draw[b, i], draw)
        key_draw = jax.random.split(before.key[b], 4)[3]
        post = refit.agent.posterior
        posterior = jax.tree.map(lambda x, b=b: x[b], post)
        params = jax.tree.map(lambda x, b=b: x[b], refit.agent.params)
        stale = jax.tree.map(lambda x, b=b: x[b], before.agent.params)
        np.testing.assert_array_equal(agent.draw_w(key_draw, params, posterior), draw)
        assert not np.array_equal(agent.draw_w(key_draw, stale, posterior), draw)


# ------------------------------------------------------------------------- phi


def test_authors_phi_init_is_folded_xavier_with_torch_biases():
    """``phi_init=authors`` on DeepSea N = 10 (W = 100, hidden 20, A D = 40): both of
    phi's kernels are >= 0 with mean ``sqrt(2 / pi) sqrt(2 / (fan_in + fan_out))``
    (within 5 standard errors), and its biases lie in ``+-1 / sqrt(fan_in)`` with
    both signs and one beyond half the bound (all 20 or more within it: 1e-6). The
    default
    keeps flax's: zero biases, kernels of both signs."""
    static = tiny(phi_init="authors", size=10, hidden=20, feature_dim=20)
    agent = agents.make_agent(static, 2)
    state = agent.init(jax.random.key(0), 100, hparams())
    layers = state.params["net"]["params"]["phi_net"]
    assert set(layers) == {"hidden", "out"}
    for name, layer in layers.items():
        kernel, bias = np.asarray(layer["kernel"]), np.asarray(layer["bias"])
        fan_in, fan_out = kernel.shape
        std = np.sqrt(2 / (fan_in + fan_out))
        assert kernel.min() >= 0, name
        error = std * np.sqrt(1 - 2 / np.pi) / np.sqrt(kernel.size)
        assert abs(kernel.mean() - std * np.sqrt(2 / np.pi)) < 5 * error, name
        bound = 1 / np.sqrt(fan_in)
        assert np.all(np.abs(bias) <= bound), name
        assert bias.min() < 0 < bias.max() and np.abs(bias).max() > bound / 2, name
    default = agents.make_agent(tiny(size=10, hidden=20, feature_dim=20), 2)
    lecun = default.init(jax.random.key(0), 100, hparams()).params["net"]["params"]
    for layer in lecun["phi_net"].values():
        np.testing.assert_array_equal(layer["bias"], 0.0)
        assert layer["kernel"].min() < 0 < layer["kernel"].max()


# --------------------------------------------------------------- refusals, defaults


@pytest.mark.parametrize(
    ("env", "options", "message"),
    [
        (
            "CartPole",
            {"psi": "table"},
            "psi=table needs an env with one-hot observations (DeepSea); "
            "CartPole-v1 has none",
        ),
        (
            "CartPole",
            {"psi": "local"},
            "psi=local needs an env with one-hot observations (DeepSea); "
            "CartPole-v1 has none",
        ),
        (
            "CartPole",
            {"schedule": "episode"},
            "schedule=episode needs an env whose episodes all last the same steps "
            "(DeepSea); CartPole-v1's can end early",
        ),
        (
            "DeepSea",
            {"schedule": "episode", "warmup": 10},
            "schedule=episode needs a warmup of whole episodes (a multiple of "
            "DeepSea-bsuite's 4 steps), got 10",
        ),
        (
            "DeepSea",
            {"psi": "tabel"},
            "psi must be one of mlp, table, one_plus, local, got 'tabel'",
        ),
        ("DeepSea", {"ties": "last"}, "ties must be one of first, random, got 'last'"),
        (
            "DeepSea",
            {"target_net": "soft"},
            "target_net must be one of copied, online, got 'soft'",
        ),
        (
            "DeepSea",
            {"schedule": 5},
            "schedule must be one of step, episode, got 5",
        ),
        (
            "DeepSea",
            {"phi_init": "xavier"},
            "phi_init must be one of lecun, authors, got 'xavier'",
        ),
    ],
)
def test_refusals_name_the_option(env, options, message):
    with pytest.raises(ValueError) as error:
        tiny(env, **options)
    assert str(error.value) == message


def test_episode_block_is_the_episode_and_step_keeps_the_default_block():
    """``schedule=episode``: a block of N steps (or the episode limit where it is
    shorter); ``schedule=step``: the default 2,000."""
    assert tiny(schedule="episode").block_steps == SIZE
    assert tiny(schedule="episode", max_steps_in_episode=2).block_steps == 2
    assert tiny().block_steps == tiny(schedule="step").block_steps == 2000


DEFAULTS = dict(
    psi="mlp", ties="first", target_net="copied", schedule="step", phi_init="lecun"
)


def test_the_defaults_are_the_old_path():
    """su's five new options default to the one path su had before them, so a config
    that names them at those values is the config that does not. (That this path
    computes what it did, bit for bit, is ``experiments.tools.bits_compare``'s check
    against the commit before the options, not a test here.)"""
    for env in ("CartPole", "DeepSea"):
        assert tiny(env, **DEFAULTS) == tiny(env)


def test_block_episode_lines_a_step_schedule_up_with_episodes():
    """``block=episode`` gives ``schedule=step`` a block of one episode; the block
    that its schedule implies is the default (null); the refusals name the option."""
    assert tiny(schedule="step", block="episode").block_steps == SIZE
    assert tiny(schedule="episode", block="episode").block_steps == SIZE
    assert tiny(block="steps").block_steps == tiny().block_steps == 2000
    with pytest.raises(ValueError, match="schedule=episode needs block=episode"):
        tiny(schedule="episode", block="steps")
    with pytest.raises(ValueError, match="block=episode needs an env whose episodes"):
        tiny("CartPole", block="episode")
    with pytest.raises(ValueError, match="block must be one of steps, episode"):
        tiny(block="step")


def test_su_learns_from_one_row_and_refuses_no_warmup():
    """su samples with replacement, so its warm-up may be shorter than a batch (one
    episode of the authors' protocol); a warm-up of 0 has no row to learn from."""
    assert tiny(warmup=1).warmup == 1
    assert tiny(schedule="episode", warmup=SIZE).warmup == SIZE
    with pytest.raises(ValueError, match="warmup must be an integer >= 1, got 0"):
        tiny(warmup=0)


def test_the_authors_protocol_is_a_valid_su_config():
    """su.AUTHORS with a warm-up of one episode is an su config on DeepSea (a table
    psi, random ties, online targets, 40 Adam steps an episode), and its block is the
    episode."""
    static, traced = make_run_config(
        "DeepSea", "su", size=SIZE, warmup=SIZE, **su_module.AUTHORS
    )
    options = static.options
    assert (options.psi, options.ties, options.target_net) == (
        "table",
        "random",
        "online",
    )
    assert (options.schedule, options.sgd_steps, options.phi_init) == (
        "episode",
        40,
        "authors",
    )
    assert static.block_steps == SIZE
    assert traced["gamma"] == 1.0 and traced["prior_precision"] == 1.0
