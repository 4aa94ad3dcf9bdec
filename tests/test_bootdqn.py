"""bootdqn: Bootstrapped DQN with randomized prior functions (Osband et al., 2018).

Known answers: with K = 1 and prior_scale = 0 it is dqn; a masked row is a dropped row
for its member only; one Adam step over the stacked members is K Adam steps; the priors
never move; the held member changes at episode ends only; the probes' closed-form Q.
"""

from __future__ import annotations

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ipblr_jax import agents
from ipblr_jax.agents.base import BLOCK_STEPS
from ipblr_jax.agents.blr_head import BLROptions
from ipblr_jax.agents.bootdqn import EnsembleAgent, EnsembleBatch, EnsembleOptions
from ipblr_jax.config import StaticConfig, default_hparams, make_config
from ipblr_jax.harness import resources, snapshot
from ipblr_jax.harness.runner import Run, RunSpec
from ipblr_jax.train import Setup, init_state, state_bytes_per_point, train_step

# The shared static fields of every agent here. The buffer holds more rows than a
# run writes (one warm-up and one block of BLOCK_STEPS), so that unwritten rows stay.
SHARED = dict(
    hidden=16,
    feature_dim=8,
    buffer_size=4096,
    batch_size=16,
    warmup=64,
    eval_episodes=2,
    max_steps_in_episode=50,
    target_period=4,
)
# Every static field the command line would pass, so that its run reuses the compile.
TINY = {**SHARED, "ensemble_size": 4}
# The BLR agents' own options, at the sizes of tests/test_train.py.
BLR = dict(blr_size=64, blr_every=64)
OBS_DIM, ACTIONS = 4, 2
# bootdqn never refits: a block is BLOCK_STEPS env steps, and a run at least one.
STEPS = SHARED["warmup"] + BLOCK_STEPS


def tiny(**changes) -> StaticConfig:
    return make_config("CartPole", "bootdqn", **{**TINY, **changes})


def other(agent: str, **changes) -> StaticConfig:
    """Another agent on the same shared fields (the BLR agents with their own)."""
    own = BLR if agent in ("ipblr", "bdqn") else {}
    return make_config("CartPole", agent, **{**SHARED, **own, **changes})


def boot_hp(**values):
    """bootdqn's hyperparameters: ``lr``, ``gamma`` and ``prior_scale``."""
    return default_hparams("bootdqn", **values)


def run_tiny(static, hparams, seeds=2, steps=STEPS, **kwargs) -> Run:
    run = Run(RunSpec(static, hparams, seeds, steps=steps, eval_every=10**9, **kwargs))
    run.run()
    return run


def random_batch(rng, rows: int) -> EnsembleBatch:
    return EnsembleBatch(
        obs=jnp.asarray(rng.normal(size=(rows, OBS_DIM)), jnp.float32),
        action=jnp.asarray(rng.integers(0, ACTIONS, rows), jnp.int32),
        reward=jnp.asarray(rng.normal(size=rows), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(rows, OBS_DIM)), jnp.float32),
        terminated=jnp.asarray(rng.random(rows) < 0.3),
    )


def numpy_priors(prior_params, obs: np.ndarray, activation: str) -> np.ndarray:
    """The frozen priors' values ``[N, K, A]`` at float rows ``obs [N, obs]``, in
    float64 numpy: each member's torso and (scaled) head, written out apart."""
    p = jax.tree.map(lambda x: np.asarray(x, np.float64), prior_params["params"])
    torso, head = p["torso"], p["head"]
    hidden = np.einsum("ni,kio->kno", obs, torso["hidden"]["kernel"])
    hidden = np.maximum(hidden + torso["hidden"]["bias"][:, None], 0)
    phi = np.einsum("kni,kio->kno", hidden, torso["features"]["kernel"])
    phi = phi + torso["features"]["bias"][:, None]
    phi = np.tanh(phi) if activation == "tanh" else np.maximum(phi, 0)
    q = np.einsum("kni,kio->kno", phi, head["kernel"]) + head["bias"][:, None]
    return q.transpose(1, 0, 2)


def loss_and_grad(agent):
    """The jitted TD loss and its gradient w.r.t. the params (the first argument)."""
    return jax.jit(jax.value_and_grad(agent.td_loss))


def leaves_equal(a, b) -> bool:
    """Every leaf bit for bit, PRNG keys (the held member's) by their key data."""

    def data(x):
        if jax.dtypes.issubdtype(getattr(x, "dtype", None), jax.dtypes.prng_key):
            return jax.random.key_data(x)
        return x

    return all(
        np.array_equal(data(x), data(y))
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    )


# ----------------------------------------------------------------------------- config


def test_config_resolves_and_checks_the_options():
    static = tiny()
    assert type(static.options) is EnsembleOptions
    assert static.options.held_draw  # the member is held for the episode
    assert not other("dqn").options.held_draw  # the others keep theirs
    assert not isinstance(static.options, BLROptions)
    assert isinstance(agents.make_agent(static, ACTIONS), EnsembleAgent)
    assert static.block_steps == BLOCK_STEPS  # no refit: the non-BLR block
    # the BLR head's options are not bootdqn's, nor is the draw (always held)
    for word in ({"prior": "zero"}, {"blr_every": 64}, {"blr_size": 64}):
        name = next(iter(word))
        with pytest.raises(ValueError, match=f"{name} does not apply to agent bootdqn"):
            tiny(**word)
    for draw in ("step", "episode"):
        with pytest.raises(ValueError, match="draw does not apply to agent bootdqn"):
            tiny(draw=draw)
    assert not static.options.masked and tiny(mask_prob=0.5).options.masked
    with pytest.raises(ValueError, match="mask_prob does not apply to agent dqn"):
        other("dqn", mask_prob=0.5)
    with pytest.raises(ValueError, match="ensemble_size must be an integer >= 1"):
        tiny(ensemble_size=0)
    for bad in (0.0, 1.5):
        with pytest.raises(ValueError, match=r"mask_prob must be in \(0, 1\]"):
            tiny(mask_prob=bad)
    assert static.options.prior_cache is True  # the priors' values are stored
    assert tiny(prior_cache=False).options.prior_cache is False
    # the library's default, on DeepSea too (its command-line presets set false)
    deepsea = make_config("DeepSea", "bootdqn", size=4)
    assert deepsea.options.prior_cache is True
    for agent in ("dqn", "ipblr", "noisynet"):
        for value in (True, False):
            with pytest.raises(
                ValueError, match=f"prior_cache does not apply to agent {agent}"
            ):
                other(agent, prior_cache=value)
    with pytest.raises(ValueError, match="prior_cache must be true or false"):
        tiny(prior_cache="yes")
    boot_hp(prior_scale=0.0).validate()  # no prior: plain bootstrapped DQN
    assert boot_hp(prior_scale=2.0).options.prior_scale == 2.0
    with pytest.raises(ValueError, match="prior_scale must be >= 0"):
        boot_hp(prior_scale=-1.0).validate()
    for agent in ("dqn", "ipblr", "noisynet"):
        with pytest.raises(
            ValueError, match=f"prior_scale does not apply to agent {agent}"
        ):
            default_hparams(agent, prior_scale=1.0)


def test_the_json_form_reads_back_with_the_ensemble_options():
    """``to_dict`` nests bootdqn's own options; ``static_from_dict`` reads them back,
    strictly: a BLR option in them is a ``ValueError``."""
    from ipblr_jax.config import static_from_dict

    static = tiny(mask_prob=0.5, prior_cache=False)
    data = json.loads(json.dumps(static.to_dict()))
    assert data["options"] == {
        "ensemble_size": 4,
        "mask_prob": 0.5,
        "prior_cache": False,
    }
    assert static_from_dict(data) == static
    data["options"]["blr_every"] = 64
    with pytest.raises(ValueError, match="blr_every does not apply to agent bootdqn"):
        static_from_dict(data)


@pytest.mark.parametrize("agent", ["ipblr", "bdqn", "noisynet", "dqn"])
def test_other_agents_keep_their_state_layout(agent):
    """bootdqn's fields add no leaf to the other agents' state (their checkpoints
    still load); its options cannot be set on them."""
    static = other(agent, target_period=None)
    shapes = jax.eval_shape(
        functools.partial(init_state, Setup.make(static)),
        default_hparams(agent).as_arrays(),
        jax.random.key(0),
    )
    names = list(snapshot.named_leaves(shapes, "state"))
    added = ("prior_params", "mask", "prior_q")
    assert names and not [n for n in names if any(a in n for a in added)]
    for word in ({"mask_prob": 0.5}, {"ensemble_size": 4}, {"prior_cache": True}):
        with pytest.raises(ValueError, match=f"does not apply to agent {agent}"):
            other(agent, **word)


# ----------------------------------------------------------------------------- loss


def test_one_member_without_prior_is_dqn():
    """K = 1, prior_scale = 0: the TD loss, its gradient and one Adam step equal dqn's
    on the same batch, from the same params (dqn's built from the member's)."""
    boot = agents.make_agent(tiny(ensemble_size=1), ACTIONS)
    dqn = agents.make_agent(other("dqn", target_period=None), ACTIONS)
    hp = boot_hp(prior_scale=0.0, gamma=0.9, lr=1e-2).as_arrays()
    dqn_hp = default_hparams("dqn", gamma=0.9, lr=1e-2).as_arrays()
    state = boot.init(jax.random.key(0), OBS_DIM, hp)
    rng = np.random.default_rng(7)
    target = jax.tree.map(  # a target network apart from the online one
        lambda x: x + 0.1 * rng.normal(size=x.shape).astype(np.float32), state.params
    )
    state = state._replace(target_params=target)
    first = lambda tree: jax.tree.map(lambda x: x[0], tree)  # noqa: E731
    dqn_state = dqn.init(jax.random.key(1), OBS_DIM, dqn_hp)
    dqn_state = dqn_state._replace(
        params=first(state.params), target_params=first(target)
    )
    batch = random_batch(rng, 32)
    # the zero prior adds exactly nothing
    np.testing.assert_array_equal(
        boot.member_q_values(state.params, state.prior_params, batch.obs)[0],
        dqn.module.apply(dqn_state.params, batch.obs),
    )
    key = jax.random.key(2)
    loss, grads = loss_and_grad(boot)(state.params, state, hp, batch, key)
    dqn_loss, dqn_grads = loss_and_grad(dqn)(
        dqn_state.params, dqn_state, dqn_hp, batch, key
    )
    np.testing.assert_allclose(loss, dqn_loss, rtol=1e-6)
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a[0], b, rtol=1e-5, atol=1e-7),
        grads,
        dqn_grads,
    )
    step = jax.jit(  # one Adam step from a fresh optimizer state
        lambda params, g: optax.apply_updates(
            params,
            agents.optimizer().update(g, agents.optimizer(hp.lr).init(params), params)[
                0
            ],
        )
    )
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a[0], b, rtol=1e-6, atol=1e-7),
        step(state.params, grads),
        step(dqn_state.params, dqn_grads),
    )


def test_masked_rows_are_dropped_for_their_member_only():
    """Member k's gradient under the bootstrap mask is its gradient on the rows in its
    sample alone: the members' losses are independent and each averages its rows."""
    members, rows = 2, 24
    agent = agents.make_agent(tiny(ensemble_size=members, mask_prob=0.5), ACTIONS)
    hp = boot_hp(gamma=0.9).as_arrays()
    state = agent.init(jax.random.key(3), OBS_DIM, hp)
    rng = np.random.default_rng(11)
    batch = random_batch(rng, rows)
    # half of the rows each (one shape, one compile), drawn apart for each member
    keep = np.stack([rng.permutation(rows) < rows // 2 for _ in range(members)], 1)
    grad = loss_and_grad(agent)
    _, masked = grad(state.params, state, hp, batch._replace(mask=keep), None)
    for k in range(members):
        kept = jax.tree.map(lambda x, k=k: x[keep[:, k]], batch._replace(mask=None))
        _, alone = grad(state.params, state, hp, kept, None)
        jax.tree.map(
            lambda a, b, k=k: np.testing.assert_allclose(
                a[k], b[k], rtol=1e-5, atol=1e-6
            ),
            masked,
            alone,
        )


def test_one_adam_over_the_stack_is_one_adam_per_member():
    """Adam acts per parameter: one update of the stacked members on the summed loss
    is, bit for bit, each member's own Adam on its own gradient (bsuite keeps one
    optimizer per member)."""
    agent = agents.make_agent(tiny(), ACTIONS)
    hp = boot_hp(lr=1e-2).as_arrays()
    state = agent.init(jax.random.key(4), OBS_DIM, hp)
    _, grads = loss_and_grad(agent)(
        state.params, state, hp, random_batch(np.random.default_rng(5), 16), None
    )

    @jax.jit
    def two_steps(params, grads):  # two steps: the moments matter on the second
        adam = agents.optimizer()
        opt_state = agents.optimizer(hp.lr).init(params)
        for _ in range(2):
            updates, opt_state = adam.update(grads, opt_state, params)
        return updates

    updates = two_steps(state.params, grads)
    for k in range(agent.options.ensemble_size):
        member = lambda tree, k=k: jax.tree.map(lambda x: x[k], tree)  # noqa: E731
        own = two_steps(member(state.params), member(grads))
        assert leaves_equal(member(updates), own), k


def test_the_stored_prior_values_give_the_recomputed_loss():
    """A batch that carries its priors' values (``prior_cache``) gives the loss and
    gradient of one that does not, and the loss reads them: other values, another
    loss."""
    agent = agents.make_agent(tiny(), ACTIONS)
    hp = boot_hp(gamma=0.9, prior_scale=3.0).as_arrays()
    state = agent.init(jax.random.key(12), OBS_DIM, hp)
    batch = random_batch(np.random.default_rng(13), 16)
    values = jax.jit(agent.prior_q_values)
    stored = batch._replace(
        prior_q=values(state.prior_params, batch.obs),
        next_prior_q=values(state.prior_params, batch.next_obs),
    )
    assert stored.prior_q.shape == (16, 4, ACTIONS)
    np.testing.assert_allclose(
        stored.prior_q,
        numpy_priors(state.prior_params, np.asarray(batch.obs), "tanh"),
        rtol=1e-5,
        atol=1e-5,
    )
    grad = loss_and_grad(agent)
    loss, grads = grad(state.params, state, hp, batch, None)
    cached_loss, cached_grads = grad(state.params, state, hp, stored, None)
    np.testing.assert_allclose(cached_loss, loss, rtol=1e-6)
    jax.tree.map(
        lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-6),
        cached_grads,
        grads,
    )
    shifted = stored._replace(next_prior_q=stored.next_prior_q + 1.0)
    assert abs(float(grad(state.params, state, hp, shifted, None)[0] - loss)) > 1e-3


def test_prior_is_scaled_by_prior_scale():
    """``Q_k = f_k + prior_scale p_k``: the same key at two scales differs by the
    difference of the scales times the prior net's output."""
    agent = agents.make_agent(tiny(), ACTIONS)
    obs = jnp.asarray(np.random.default_rng(6).normal(size=(5, OBS_DIM)), jnp.float32)
    q = {}
    for scale in (1.0, 5.0):
        state = agent.init(jax.random.key(8), OBS_DIM, boot_hp(prior_scale=scale))
        q[scale] = agent.member_q_values(state.params, state.prior_params, obs)
        if scale == 1.0:
            prior_out = jax.vmap(agent.module.apply, (0, None))(state.prior_params, obs)
    np.testing.assert_allclose(q[5.0] - q[1.0], 4 * prior_out, rtol=1e-4, atol=1e-5)
    assert float(jnp.abs(prior_out).mean()) > 0.1


# ----------------------------------------------------------------------------- training


@pytest.fixture(scope="module")
def runs():
    static = tiny()
    hp = (boot_hp(lr=1e-2),)
    return run_tiny(static, hp), run_tiny(static, hp), static


@pytest.fixture(scope="module")
def start(runs):
    """The first run's agents after the warm-up, which does not learn: the initial
    ones (the compiled program of ``runs``, reused)."""
    fresh = Run(runs[0].spec)
    fresh.start()
    return fresh.state.agent


def test_priors_never_change_and_members_stay_apart(runs, start):
    """The priors are bit for bit the initial ones (Adam holds the members only);
    the members differ at init and after training; greedy_q is their mean."""
    run, _, _ = runs
    assert leaves_equal(run.state.agent.prior_params, start.prior_params)
    assert not leaves_equal(run.state.agent.params, start.params)  # it learned
    mu = run.state.opt_state.inner_state[0].mu
    assert jax.tree.structure(mu) == jax.tree.structure(start.params)
    agent = run.program.setup.agent
    obs = jnp.asarray(np.random.default_rng(9).normal(size=(8, OBS_DIM)), jnp.float32)
    member_q, greedy_q = jax.jit(agent.member_q_values), jax.jit(agent.greedy_q)
    apply = jax.jit(agent.module.apply)
    for state in (start, run.state.agent):
        point = jax.tree.map(lambda x: x[0], state)
        for tree in (point.params, point.prior_params):
            kernels = [x for x in jax.tree.leaves(tree) if x.ndim == 3]
            assert len(kernels) == 3
            for x in kernels:
                flat = np.asarray(x).reshape(x.shape[0], -1)
                assert len({row.tobytes() for row in flat}) == x.shape[0]
        q = member_q(point.params, point.prior_params, obs)  # [K, 8, A]
        gaps = [float(jnp.abs(q[i] - q[j]).max()) for i in range(4) for j in range(i)]
        assert min(gaps) > 1e-2
        # the greedy values are the ensemble mean (a Python loop over the members)
        loop = [
            apply(jax.tree.map(lambda x, k=k: x[k], point.params), obs)
            + apply(jax.tree.map(lambda x, k=k: x[k], point.prior_params), obs)
            for k in range(4)
        ]
        np.testing.assert_allclose(
            greedy_q(point, obs), np.mean(loop, 0), rtol=1e-5, atol=1e-5
        )


def test_the_buffer_holds_each_rows_prior_values(runs):
    """Every written row holds its priors' values at ``obs`` and ``next_obs`` (a
    float64 numpy forward of the frozen nets); the unwritten rows hold zeros."""
    run, _, static = runs
    buffer, written = run.state.buffer, run.state.step[0]
    assert written == STEPS < static.buffer_size
    for p in range(2):
        prior = jax.tree.map(lambda x, p=p: x[p], run.state.agent.prior_params)
        for obs, stored in (
            (buffer.obs, buffer.prior_q),
            (buffer.next_obs, buffer.next_prior_q),
        ):
            rows = np.asarray(obs[p, :written], np.float64)
            truth = numpy_priors(prior, rows, static.activation)
            np.testing.assert_allclose(stored[p, :written], truth, rtol=1e-5, atol=1e-5)
            assert not np.asarray(stored[p, written:]).any()


def test_deepsea_stores_the_prior_values_of_its_cells():
    """On DeepSea (index observations) the stored values are the priors' at the
    cell's one-hot row; the index ``W``, the all-zeros observation, included."""
    static = make_config("DeepSea", "bootdqn", **TINY, size=4, prior_cache=True)
    setup = Setup.make(static)
    hp = boot_hp(prior_scale=2.0).as_arrays()
    fill = jax.jit(
        lambda s: jax.lax.scan(
            lambda s, _: (train_step(setup, hp, s, learn=False)[0], None), s, length=30
        )[0]
    )
    state = fill(init_state(setup, hp, jax.random.key(14)))
    width = setup.env.obs_dim
    one_hot = np.eye(width + 1)[:, :width]  # row W: the all-zeros observation
    for obs, stored in (
        (state.buffer.obs, state.buffer.prior_q),
        (state.buffer.next_obs, state.buffer.next_prior_q),
    ):
        index = np.asarray(obs[:30])
        truth = numpy_priors(
            state.agent.prior_params, one_hot[index], static.activation
        )
        np.testing.assert_allclose(stored[:30], truth, rtol=1e-5, atol=1e-5)


def test_same_seed_is_bitwise_equal_and_seeds_differ(runs, start):
    first, second, static = runs
    a, b = first.metrics(), second.metrics()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    assert leaves_equal(first.state.agent, second.state.agent)
    # the two seeds of the run: other inits, other episodes
    for x in jax.tree.leaves((start.params, start.prior_params)):
        if x.ndim == 4:  # [P, K, in, out] kernels
            assert not np.array_equal(x[0], x[1])
    returns = a["episode_return"][0]
    assert not np.array_equal(returns[0], returns[1], equal_nan=True)
    other = run_tiny(static, first.spec.hparams, seed=1)
    assert other.compile_s == 0.0  # a new seed does not recompile
    assert not np.array_equal(other.metrics()["loss"], a["loss"])


def test_memory_estimate_counts_the_ensemble(runs):
    """The params part holds K online and K target nets, the agent part the K prior
    nets; Adam two moments of the K online ones; the buffer the priors' values per row
    (prior_cache) and a [K] mask per row only with mask_prob < 1."""
    _, _, static = runs
    members = static.options.ensemble_size
    hidden, dim = static.hidden, static.feature_dim
    net = OBS_DIM * hidden + hidden + hidden * dim + dim + dim * ACTIONS + ACTIONS
    hp = boot_hp()
    parts = state_bytes_per_point(static, hp)
    assert parts["params"] == 2 * members * net * 4
    # the frozen priors, and the key that holds the episode's member (8 bytes)
    assert parts["agent"] == members * net * 4 + 8
    assert 2 * members * net * 4 <= parts["optimizer"] < 2 * members * net * 4 + 64
    row = (2 * OBS_DIM + 2) * 4 + 1  # obs, next_obs, action, reward, terminated
    row += 2 * members * ACTIONS * 4  # the priors' values at obs and next_obs
    assert parts["buffer"] == static.buffer_size * row
    uncached = state_bytes_per_point(tiny(prior_cache=False), hp)
    assert uncached["buffer"] == static.buffer_size * (row - 2 * members * ACTIONS * 4)
    masked = state_bytes_per_point(tiny(mask_prob=0.5), hp)
    assert masked["buffer"] == static.buffer_size * (row + members)
    spec = RunSpec(static, (hp,), seeds=3, steps=STEPS)
    estimate = resources.memory_estimate(spec)
    assert estimate["per_point"] == parts
    assert estimate["needed"] == int(parts["total"] * resources.MEMORY_FACTOR * 3)


def test_the_command_line_runs_and_load_agents_reads_it(runs, tmp_path):
    """``experiments.run agent=bootdqn`` with the fixture's config is the fixture's
    run (reusing its compile): ``load_agents`` gives its agents, priors included, bit
    for bit; ``greedy`` is the ensemble mean's argmax and ``explore`` a member's."""
    from experiments.command import run as run_cli
    from experiments.command.trained import load_agents

    words = [f"{k}={v}" for k, v in TINY.items()]
    out = tmp_path / "boot"
    # The fixture's HParams default prior_scale, not CartPole's tuned one.
    scale = f"prior_scale={boot_hp().options.prior_scale:g}"
    argv = ["env=CartPole", "agent=bootdqn", *words, "lr=1e-2", scale, "seeds=2"]
    argv.append(f"steps={STEPS}")
    assert run_cli.main([*argv, f"out={out}"]) == 0
    loaded = load_agents(out)
    assert [a.seed_index for a in loaded] == [0, 1]
    for p, trained in enumerate(loaded):
        point = jax.tree.map(lambda x, p=p: x[p], runs[0].state.agent)
        assert leaves_equal(trained.state, point)
    obs = np.zeros((3, OBS_DIM), np.float32)
    q = np.asarray(loaded[0].q_values(obs))
    assert q.shape == (3, ACTIONS) and np.all(np.isfinite(q))
    np.testing.assert_array_equal(loaded[0].greedy(obs), q.argmax(-1))
    draws = {int(loaded[0].explore(jax.random.key(k), obs[0])) for k in range(8)}
    assert draws <= {0, 1}


# ----------------------------------------------------------------------------- acting


def test_held_member_changes_only_at_episode_ends():
    """Each step acts greedily on the member its episode key holds; that member is
    redrawn at each episode end and only there, uniformly over the K."""
    static = tiny(ensemble_size=5, max_steps_in_episode=5, warmup=16)
    setup = Setup.make(static)
    agent = setup.agent
    hp = boot_hp(lr=1e-2).as_arrays()

    def body(state, _):
        member = agent.held_member(state.agent.draw_key)
        q = agent.member_q_values(
            state.agent.params, state.agent.prior_params, state.obs
        )[member]
        state, metrics = train_step(setup, hp, state, learn=True)
        action = state.buffer.action[(state.step - 1) % static.buffer_size]
        return state, (member, jnp.argmax(q) == action, metrics.done)

    steps = jax.jit(lambda s: jax.lax.scan(body, s, length=40))
    _, (members, greedy, done) = steps(init_state(setup, hp, jax.random.key(0)))
    members, done = np.asarray(members), np.asarray(done)
    assert np.all(greedy)
    assert done.sum() == 8  # truncated every 5 steps
    changed = members[1:] != members[:-1]
    assert not np.any(changed & ~done[:-1])  # never within an episode
    assert len(set(members.tolist())) >= 3  # a fresh draw per episode
    counts = np.bincount(
        jax.vmap(agent.held_member)(jax.random.split(jax.random.key(1), 5000)),
        minlength=5,
    )
    assert np.all(np.abs(counts - 1000) < 5 * np.sqrt(5000 * 0.2 * 0.8)), counts


# ----------------------------------------------------------------------------- probes

PROBE = {**TINY, "feature_dim": 16, "buffer_size": 2000, "batch_size": 32}
PROBE.update(warmup=200, max_steps_in_episode=10, ensemble_size=8)


@pytest.mark.parametrize("env_id", ["Probe-OneStep", "Probe-TwoStep"])
def test_probe_values(env_id):
    """The ensemble mean learns the closed-form V(s_k) = max_a Q(s_k, a) on every
    seed of 16 (tests/test_train.py's tolerance). V, not each Q(s, a): the probes'
    two actions tie, and a member acting greedily for its episode never tries the
    one it values lower, so on some seeds no member ever takes a second action at
    s1 and its Q keeps its start (2 of 32 seeds on one Intel Xeon): a fact of
    greedy members on ties, not a learning error."""
    gamma = 0.9
    static = make_config(env_id, "bootdqn", **PROBE)
    hp = boot_hp(lr=3e-3, gamma=gamma, prior_scale=1.0)
    seeds = 16
    # one block: 2,000 learning steps after the warm-up
    run = run_tiny(static, (hp,), seeds=seeds, steps=static.warmup + BLOCK_STEPS)
    agent = run.program.setup.agent
    length = 1 if env_id == "Probe-OneStep" else 2
    truth = gamma ** (length - 1 - np.arange(length))  # V(s_k)
    for point in range(seeds):
        state = jax.tree.map(lambda x, p=point: x[p], run.state.agent)
        q = agent.greedy_q(state, jnp.eye(length))  # [S, A]
        np.testing.assert_allclose(q.max(-1), truth, atol=0.1, err_msg=str(point))


# ----------------------------------------------------------------------------- resume


def test_masked_run_is_key_clean_and_resumes_bit_exact():
    """mask_prob < 1 stores each row's mask in the buffer (a checkpoint entry); a run
    restored after one chunk ends bitwise equal to the uninterrupted one."""
    static = tiny(mask_prob=0.5)
    steps = static.warmup + 2 * static.block_steps  # two chunks of one block
    spec = RunSpec(
        static, (boot_hp(),), seeds=2, steps=steps, eval_every=10**9, chunk_blocks=1
    )
    whole = Run(spec)
    with jax.debug_key_reuse(True):
        whole.run()
    mask = np.asarray(whole.state.buffer.mask)  # [P, buffer, K], `steps` rows written
    assert steps < static.buffer_size
    assert mask.shape == (2, static.buffer_size, 4) and not mask[:, steps:].any()
    assert abs(mask[:, :steps].mean() - 0.5) < 0.05
    part = Run(spec)
    part.start()
    part.run_chunk()
    data = part.snapshot()
    assert "state/buffer/mask" in data
    resumed = Run(spec)
    resumed.restore(data)
    resumed.run()
    a, b = whole.metrics(), resumed.metrics()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert leaves_equal(whole.state.agent, resumed.state.agent)
