"""DeepSea (bsuite) as gymnax >= 1.0 ships it: pinned by hand-played episodes.

Before gymnax 1.0 the env was broken: with a fixed action map, always pressing one
action solved it. These tests play it by hand under the action map, check that
gymnax's map is fixed across resets and the same for every seed (``mapping=shared``),
and run the size through the config and the command line. The program's own mapping
per seed (``mapping=seed``, bsuite's mapping per run) and its compact observations
(an index per cell, the first layer a row lookup, equal to the one-hot matmul) are
tested below them.
"""

from __future__ import annotations

import dataclasses
import json

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.deepsea.measures import authors_learning_time
from ipblr_jax import agents, envs
from ipblr_jax.config import (
    StaticConfig,
    default_hparams,
    make_config,
    static_from_dict,
)
from ipblr_jax.harness.history import first_run
from ipblr_jax.harness.runner import Run, RunSpec
from ipblr_jax.train import (
    Setup,
    evaluate,
    init_state,
    state_bytes_per_point,
    train_step,
)

SIZE = 6
BLR_AGENTS = ("ipblr", "bdqn")


def config(env: str, agent: str = "ipblr", **changes) -> StaticConfig:
    """``make_config`` with the BLR agents' own options of ``BLR`` (tests' sizes)."""
    own = BLR if agent in BLR_AGENTS else {}
    return make_config(env, agent, **{**own, **changes})


def hparams_of(setup_or_static):
    """The default hyperparameters of a setup's (or a static config's) agent, as
    arrays."""
    static = getattr(setup_or_static, "static", setup_or_static)
    return default_hparams(static.agent).as_arrays()


def play(env, params, policy, key):
    """One episode; ``policy(state) -> action``. Returns (return, steps, terminated)."""
    obs, state = env.reset(key, params)
    total, steps = 0.0, 0
    while True:
        key, key_step = jax.random.split(key)
        action = policy(state)
        obs, state, reward, terminated, truncated, _ = env.step(
            key_step, state, action, params
        )
        total, steps = total + float(reward), steps + 1
        if terminated or truncated:
            return total, steps, bool(terminated)


def test_always_right_under_the_map_finds_the_treasure():
    env, params = envs.make_env("DeepSea-bsuite", size=SIZE)
    right = lambda state: state.action_mapping[state.row, state.column]  # noqa: E731
    total, steps, terminated = play(env, params, right, jax.random.key(0))
    assert steps == SIZE and terminated
    assert total == pytest.approx(1 - 0.01, abs=1e-6)  # N moves of cost 0.01 / N


@pytest.mark.parametrize("seed", [0, 1])
def test_never_right_gets_nothing(seed):
    env, params = envs.make_env("DeepSea-bsuite", size=SIZE)
    left = lambda state: 1 - state.action_mapping[state.row, state.column]  # noqa: E731
    total, steps, _ = play(env, params, left, jax.random.key(seed))
    assert steps == SIZE and total == 0.0


def test_one_action_always_does_not_solve_it():
    """The pre-1.0 bug: the map is random per cell, so no constant action works."""
    env, params = envs.make_env("DeepSea-bsuite", size=SIZE)
    for action in (0, 1):
        total, _, _ = play(env, params, lambda state, a=action: a, jax.random.key(0))
        assert total < 0.5


def test_the_action_map_is_fixed_across_resets_and_shared_by_seeds():
    env, params = envs.make_env("DeepSea-bsuite", size=SIZE)
    maps = [env.reset(jax.random.key(k), params)[1].action_mapping for k in range(4)]
    other, _ = envs.make_env("DeepSea-bsuite", size=SIZE)  # another run, another seed
    maps.append(other.reset(jax.random.key(9), params)[1].action_mapping)
    for mapping in maps[1:]:
        np.testing.assert_array_equal(mapping, maps[0])
    assert 0 < int(maps[0].sum()) < SIZE * SIZE  # a real map, not all one action


def test_the_stochastic_variant_is_bsuites():
    """``stochastic=true`` is gymnax's ``deterministic=False`` (bsuite's
    ``deep_sea_stochastic``): always-right reaches the treasure with probability
    ``(1 - 1/N)^(N - 1)`` (N = 6: 0.40; 400 episodes, within 0.1, 4 standard errors),
    and its treasure is noisy. The deterministic env's config does not write the
    option, so configs saved before it read the same; the stochastic one does, and
    reads back."""
    static = make_config("DeepSea", size=SIZE, stochastic=True)
    env = Setup.make(static).env
    assert not env.params.deterministic
    assert Setup.make(make_config("DeepSea", size=SIZE)).env.params.deterministic
    right = lambda state: state.action_mapping[state.row, state.column]  # noqa: E731

    @jax.jit
    def episode(key):
        key_reset, key = jax.random.split(key)
        _, state = env.env.reset(key_reset, env.params)

        def body(carry, key):
            state, total = carry
            _, state, reward, _, _, _ = env.env.step(
                key, state, right(state), env.params
            )
            return (state, total + reward), state.column

        (_, total), columns = jax.lax.scan(
            body, (state, 0.0), jax.random.split(key, SIZE)
        )
        return total, columns[-2] == SIZE - 1  # the last row's cell before the step

    totals, found = jax.vmap(episode)(jax.random.split(jax.random.key(0), 400))
    chance = (1 - 1 / SIZE) ** (SIZE - 1)
    assert float(np.mean(found)) == pytest.approx(chance, abs=0.1)
    assert float(np.std(np.asarray(totals)[np.asarray(found)])) > 0.5  # noisy treasure
    assert (
        "stochastic"
        not in make_config("DeepSea", size=SIZE).to_dict()["env"]["options"]
    )
    assert static_from_dict(static.to_dict()) == static
    with pytest.raises(ValueError, match="stochastic must be true or false, got 1"):
        make_config("DeepSea", size=SIZE, stochastic=1)


def test_stochastic_episodes_carry_bsuites_flags():
    """On stochastic DeepSea each finished episode carries bsuite's flags, read from
    gymnax's running counts; here they are checked against the trajectory itself:
    bad iff a "left" was taken in a cell with row == column, treasure iff "right" was
    taken in the last column (the last row's). Random actions, 1000 episodes of
    N = 4: their bad fraction is the report's closed form for the random policy
    (within 4 standard errors, 0.052); the deterministic env carries no flags."""
    from experiments.deepsea.stochastic import random_bad_fraction

    size = 4
    env = Setup.make(make_config("DeepSea", size=size, stochastic=True)).env
    assert Setup.make(make_config("DeepSea", size=size)).env.episode_flags(0, 0) is None

    @jax.jit
    def episodes(key):
        key_start, key_map, key = jax.random.split(key, 3)
        _, state = env.start(key_start, key_map)

        def body(carry, key):
            state, bad_so_far = carry
            key_action, key_step = jax.random.split(key)
            action = jax.random.bernoulli(key_action).astype(jnp.int32)
            right = action == state.action_mapping[state.row, state.column]
            bad = bad_so_far | (~right & (state.row == state.column))
            treasure = right & (state.column == size - 1)
            _, next_state, _, terminated, truncated, _ = env.step(
                key_step, state, action
            )
            done = terminated | truncated
            flags = env.episode_flags(state, next_state)
            return (next_state, bad & ~done), (done, bad, treasure, *flags)

        _, out = jax.lax.scan(
            body, (state, jnp.zeros((), bool)), jax.random.split(key, 1000 * size)
        )
        return out

    done, bad, treasure, flag_bad, flag_treasure = (
        np.asarray(x) for x in episodes(jax.random.key(3))
    )
    assert done.sum() == 1000
    np.testing.assert_array_equal(flag_bad[done], bad[done])
    np.testing.assert_array_equal(flag_treasure[done], treasure[done])
    assert 0 < treasure[done].sum() < 1000
    assert not np.any(bad[done] & treasure[done])
    chance = random_bad_fraction(size)
    assert float(np.mean(bad[done])) == pytest.approx(chance, abs=0.052)
    assert random_bad_fraction(size, stochastic=False) == pytest.approx(1 - 2**-size)


def test_the_stop_rule_reads_the_flags_where_they_are_recorded():
    """Noisy returns, all below 0.5, with no bad episode by bsuite's flag: solved on
    the flags at its first episode; the same returns without flags never solve."""
    from ipblr_jax.harness.history import History, bad_episodes, learning_time_of
    from ipblr_jax.train import StepMetrics

    returns = np.array([[-0.3, 0.2, -1.1, 0.4]])
    steps = StepMetrics(
        done=np.ones((1, 4), bool),
        episode_return=returns,
        episode_length=np.full((1, 4), 4),
        loss=np.zeros((1, 4)),
        episode_bad=np.zeros((1, 4), bool),
        episode_treasure=np.array([[False, True, False, False]]),
    )
    flagged, plain = History(1), History(1)
    flagged.add_steps(steps, 0)
    plain.add_steps(steps._replace(episode_bad=None, episode_treasure=None), 0)
    assert flagged.all_solved(1, 0.5) and not plain.all_solved(1, 0.5)
    arrays = flagged.arrays()
    np.testing.assert_array_equal(arrays["episode_treasure"], [[0, 1, 0, 0]])
    assert "episode_bad" not in plain.arrays()
    back = History.from_arrays(1, arrays, ()).arrays()
    np.testing.assert_array_equal(back["episode_bad"], arrays["episode_bad"])
    assert (
        learning_time_of(bad_episodes(returns[0], 0.5, arrays["episode_bad"][0])) == 1
    )
    assert learning_time_of(bad_episodes(returns[0], 0.5)) is None


def test_size_is_a_static_field_with_clear_errors():
    static = make_config("DeepSea", size=SIZE)
    assert (static.env_id, static.env.options.size, static.max_steps_in_episode) == (
        "DeepSea-bsuite",
        SIZE,
        SIZE,
    )
    assert make_config("DeepSea").env.options.size == 8  # gymnax's own default
    assert make_config("CartPole").env.options == envs.NoEnvOptions()  # no size
    with pytest.raises(
        ValueError, match="size does not apply to agent ipblr on env CartPole-v1"
    ):
        make_config("CartPole", size=10)
    with pytest.raises(ValueError, match=r"must be an integer in \[2, 100\], got 1"):
        make_config("DeepSea", size=1)


def test_the_command_line_sweeps_the_size():
    from experiments.command import plan

    words = ["env=DeepSea", "size=[4,6]", "episodes=50", "warmup=100", "blr_every=100"]
    runs = plan.parse_plan(words + ["blr_size=100"]).runs
    assert [(r.label, r.static.env.options.size, r.spec.steps) for r in runs] == [
        ("ipblr size=4", 4, 200),
        ("ipblr size=6", 6, 300),
    ]


def test_a_short_run_on_deepsea_flattens_the_grid():
    static = make_config(
        "DeepSea",
        size=4,
        hidden=8,
        feature_dim=4,
        buffer_size=256,
        batch_size=8,
        blr_size=32,
        warmup=32,
        blr_every=32,
        eval_episodes=2,
    )
    hp = (default_hparams("ipblr"),)
    run = Run(RunSpec(static, hp, seeds=2, steps=96, eval_every=10**9))
    metrics = run.run()
    assert run.program.setup.env.obs_dim == 16
    assert np.all(metrics["episode_length"][metrics["episode_length"] > 0] == 4)
    returns = metrics["episode_return"][np.isfinite(metrics["episode_return"])]
    assert np.all((returns <= 0.99 + 1e-6) & (returns >= -0.01 - 1e-6))
    assert np.all(np.isfinite(metrics["loss"])) and metrics["failed"].sum() == 0
    buffer = jnp.asarray(run.state.buffer.obs)  # [P, rows]: one int32 cell index a row
    assert buffer.shape == (2, 256) and buffer.dtype == jnp.int32
    assert int(buffer.max()) <= 16


def test_learning_time_is_bsuites_rule_by_hand():
    from ipblr_jax.harness.history import learning_time

    # bad fractions: 1, 1, 2/3 -> first below 0.9 at episode 3
    assert learning_time([0, 0, 0.99, 0.99], 0.5) == 3
    # 10 bad then good: fraction 10/11 = 0.909 >= 0.9, 10/12 = 0.833 < 0.9
    assert learning_time([0] * 10 + [0.99] * 5, 0.5) == 12
    assert learning_time([0] * 50, 0.5) is None
    assert learning_time([], 0.5) is None


# The shared fields of every agent here; the BLR agents add their own (BLR).
PROBE = dict(
    hidden=8,
    feature_dim=8,
    buffer_size=512,
    batch_size=16,
    warmup=32,
    eval_episodes=1,
    max_steps_in_episode=4,
)
BLR = dict(blr_size=32, blr_every=32)


@pytest.mark.parametrize("solve_return, stops_early", [(0.5, True), (2.0, False)])
def test_a_run_stops_once_every_seed_has_solved(solve_return, stops_early):
    """Probe-OneStep pays 1 every episode: every seed solves at its first episode, so
    the run stops at the first chunk end; a threshold no return reaches runs the
    whole budget (4 chunks). dqn never refits: its block is the fixed one (2,000
    steps), so a chunk is one block here."""
    static = config("Probe-OneStep", "dqn", **PROBE)
    spec = RunSpec(
        static,
        (default_hparams("dqn"),),
        seeds=2,
        steps=static.warmup + 4 * static.block_steps,
        episodes=0,
        solve_return=solve_return,
        eval_every=10**9,
        chunk_blocks=1,
    )
    assert spec.num_chunks == 4
    run = Run(spec)
    metrics = run.run()
    first_chunk = static.warmup + static.block_steps
    assert run.steps_done == (first_chunk if stops_early else spec.total_steps)
    assert metrics["loss"].shape[:2] == (1, 2)


# ----------------------------------------------------------------------------- mapping


# The probe config, with DeepSea's own episode limit (N steps).
DEEPSEA = {k: v for k, v in PROBE.items() if k != "max_steps_in_episode"}


def setup_of(agent="ipblr", **changes):
    return Setup.make(config("DeepSea", agent, **{"size": SIZE, **DEEPSEA, **changes}))


def shared_mapping(size=SIZE):
    return np.asarray(envs.make_env("DeepSea-bsuite", size=size)[0].action_mapping)


def first_mapping(setup, key):
    state = init_state(setup, hparams_of(setup), key)
    return np.asarray(state.env_state.action_mapping), state


def test_mapping_defaults_to_seed_on_deepsea_only():
    assert make_config("DeepSea").env.options.mapping == "seed"
    shared = make_config("DeepSea", mapping="shared")
    assert shared.env.options.mapping == "shared"
    assert not hasattr(make_config("CartPole").env.options, "mapping")
    assert setup_of().env.mapping == "seed"
    assert Setup.make(config("CartPole", **PROBE)).env.mapping is None
    with pytest.raises(
        ValueError, match="mapping does not apply to agent ipblr on env CartPole-v1"
    ):
        make_config("CartPole", mapping="seed")
    with pytest.raises(ValueError, match="mapping must be one of seed, shared"):
        make_config("DeepSea", mapping="run")


def test_the_json_form_holds_the_env_options():
    """``to_dict`` nests DeepSea's size and mapping under ``env``; they read back, and
    an option that DeepSea does not have is a ``ValueError``."""
    from ipblr_jax.config import static_from_dict

    static = make_config("DeepSea", size=SIZE, mapping="shared")
    data = json.loads(json.dumps(static.to_dict()))
    assert data["env"]["options"] == {"size": SIZE, "mapping": "shared"}
    assert static_from_dict(data) == static
    data["env"]["options"]["width"] = 3
    with pytest.raises(ValueError, match="width does not apply to env DeepSea-bsuite"):
        static_from_dict(data)


def test_the_command_line_defaults_mapping_to_seed():
    from experiments.command import plan

    runs = plan.parse_plan(["env=DeepSea", "size=6"]).runs
    assert runs[0].static.env.options.mapping == "seed"


def test_shared_is_gymnax_mapping_from_key_zero():
    by_hand = jax.random.bernoulli(jax.random.key(0), 0.5, (SIZE, SIZE))
    np.testing.assert_array_equal(shared_mapping(), np.asarray(by_hand, np.int32))
    setup = setup_of(mapping="shared")
    for seed in (0, 1):
        mapping, _ = first_mapping(setup, jax.random.key(seed))
        np.testing.assert_array_equal(mapping, shared_mapping())


def steps_of(setup, state, length):
    """``length`` exploring env steps without learning; the mapping at each."""

    def body(state, _):
        state, metrics = train_step(setup, hparams_of(setup), state, learn=False)
        return state, (state.env_state.action_mapping, metrics.done)

    return jax.lax.scan(body, state, length=length)


def test_seed_mapping_is_fixed_within_a_seed_and_differs_across_seeds():
    setup = setup_of()
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(3), i))(jnp.arange(4))
    maps = [first_mapping(setup, key)[0] for key in keys]
    for i, mapping in enumerate(maps):
        assert 0 < mapping.sum() < SIZE * SIZE
        assert not np.array_equal(mapping, shared_mapping())
        assert all(not np.array_equal(mapping, other) for other in maps[i + 1 :])
    _, state = first_mapping(setup, keys[0])
    _, (held, done) = steps_of(setup, state, 10 * SIZE)
    assert int(done.sum()) == 10  # ten episodes, nine resets within the scan
    np.testing.assert_array_equal(held, np.broadcast_to(maps[0], held.shape))


def test_seed_mappings_are_half_ones():
    """Bernoulli(1/2) per cell: over 200 seeds of 10 x 10 cells the fraction of ones
    is within 4 standard deviations (sqrt(1/4 / 20000) = 0.0035) of one half."""
    setup = Setup.make(config("DeepSea", size=10, **DEEPSEA))
    keys = jax.random.split(jax.random.key(7), 200)
    maps = jax.vmap(lambda k: init_state(setup, hparams_of(setup), k))(keys)
    ones = np.asarray(maps.env_state.action_mapping).mean()
    assert abs(ones - 0.5) < 4 * np.sqrt(0.25 / 20_000)


def play_program(setup, env_state, policy, episodes):
    """Episodes through the program's env (its step keeps the held mapping): each
    episode's return, with ``policy(row, column) -> action``."""
    env, returns, total = setup.env, [], 0.0
    key = jax.random.key(0)
    while len(returns) < episodes:
        key, key_step = jax.random.split(key)
        action = policy(int(env_state.row), int(env_state.column))
        _, env_state, reward, terminated, truncated, _ = env.step(
            key_step, env_state, jnp.int32(action)
        )
        total += float(reward)
        if terminated or truncated:
            returns, total = returns + [total], 0.0
    return returns


def test_right_under_the_seed_mapping_returns_099_and_left_nothing():
    setup = setup_of()
    mapping, state = first_mapping(setup, jax.random.key(11))
    right = lambda row, column: mapping[row, column]  # noqa: E731
    left = lambda row, column: 1 - mapping[row, column]  # noqa: E731
    # bsuite: 1 for the treasure less N moves right of cost 0.01 / N each
    assert play_program(setup, state.env_state, right, 3) == pytest.approx([0.99] * 3)
    assert play_program(setup, state.env_state, left, 3) == [0.0] * 3
    shared = lambda row, column: shared_mapping()[row, column]  # noqa: E731
    assert play_program(setup, state.env_state, shared, 1)[0] < 0.5


class MappingPlayer:
    """A stand-in agent whose greedy action is "right" under ``mapping``."""

    def __init__(self, mapping):
        self.mapping = jnp.asarray(mapping)

    def greedy_action(self, agent_state, key, index):
        del agent_state, key
        row, column = index // SIZE, index % SIZE
        return self.mapping[jnp.minimum(row, SIZE - 1), column].astype(jnp.int32)


def test_evaluation_plays_the_points_own_mapping():
    setup = setup_of(eval_episodes=3)
    mapping, state = first_mapping(setup, jax.random.key(5))
    player = dataclasses.replace(setup, agent=MappingPlayer(mapping))
    returns = evaluate(player, None, state.env_state, jax.random.key(1))
    np.testing.assert_allclose(returns, 0.99, atol=1e-6)
    _, other = first_mapping(setup, jax.random.key(6))
    assert np.all(
        np.asarray(evaluate(player, None, other.env_state, jax.random.key(1))) < 0.5
    )


# ----------------------------------------------------------------------------- compact


def test_observations_are_held_as_cell_indices():
    env = setup_of().env
    assert (env.obs_shape, env.obs_dtype, env.one_hot_width) == ((), jnp.int32, 36)
    grid = jnp.eye(SIZE * SIZE).reshape(-1, SIZE, SIZE)
    np.testing.assert_array_equal(jax.vmap(env.encode)(grid), np.arange(SIZE * SIZE))
    assert int(env.encode(jnp.zeros((SIZE, SIZE)))) == SIZE * SIZE  # after the last row
    cartpole = Setup.make(config("CartPole", **PROBE | {"max_steps_in_episode": 50}))
    cartpole = cartpole.env
    assert (cartpole.obs_shape, cartpole.one_hot_width) == ((4,), None)


# Every family once (bdqn shares ipblr's network and head).
COMPACT_AGENTS = [name for name in agents.FAMILIES if name != "bdqn"]


def perturbed(state):
    """``state`` with every float leaf moved off its initial value (a BLR head's and
    su's zero means among them), so that the Q-values depend on every network that
    they are made from."""
    leaves, tree = jax.tree.flatten(state)
    keys = jax.random.split(jax.random.key(5), len(leaves))
    moved = [
        x + 0.5 * jax.random.normal(k, x.shape, x.dtype)
        if jnp.issubdtype(x.dtype, jnp.floating)
        else x
        for x, k in zip(leaves, keys, strict=True)
    ]
    return jax.tree.unflatten(tree, moved)


def forward(agent, params, state, obs, key):
    """The network's output for every agent, through its own Q-values (the agent
    protocol's ``q_values``) at ``params``."""
    return agent.q_values(state, params, obs, key)


def assert_gradients_match(by_index, by_matmul):
    """Each gradient leaf within 1e-6 of that leaf's largest entry (float32 rounding).

    The two are not compiled alike: XLA orders the batch sums (a bias gradient is the
    sum of the batch's cotangents) differently in the two programs, and the noisy
    weight's gradient associates its products differently (``g eps_out`` times
    ``eps_in[i]`` against ``g`` times ``eps_in eps_out``). Measured here: at most
    3e-7 of the leaf's largest entry, and many leaves bitwise equal.
    """
    for a, b in zip(jax.tree.leaves(by_index), jax.tree.leaves(by_matmul), strict=True):
        scale = float(np.max(np.abs(b)))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * scale)


def compact_setup(agent_name):
    own = {"ensemble_size": 3} if agent_name == "bootdqn" else {}
    return setup_of(agent_name, hidden=16, feature_dim=8, **own)


@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("agent_name", COMPACT_AGENTS)
def test_the_row_lookup_is_the_one_hot_matmul(agent_name, noise):
    """Over a batch with repeated cells and the all-zeros row: the forward pass
    bitwise (the matmul sums one nonzero product per output, which the lookup takes),
    and the gradient w.r.t. every param, the first layer's kernel and bias included
    (:func:`assert_gradients_match`)."""
    if noise and agent_name != "noisynet":
        pytest.skip("only noisynet has noise in its first layer")
    setup = compact_setup(agent_name)
    agent, width = setup.agent, setup.env.one_hot_width
    state = perturbed(agent.init(jax.random.key(0), width, hparams_of(setup)))
    rng = np.random.default_rng(2024)
    index = jnp.asarray(np.r_[rng.integers(0, width, 60), [width] * 4], jnp.int32)
    one_hot = jax.nn.one_hot(index, width, dtype=jnp.float32)  # width: all zeros
    key = jax.random.key(1) if noise else None
    net = jax.jit(lambda params, obs: forward(agent, params, state, obs, key))
    out = net(state.params, index)
    chex.assert_trees_all_equal(out, net(state.params, one_hot))
    cotangent = jax.random.normal(jax.random.key(2), out.shape)
    grad = jax.jit(jax.grad(lambda params, obs: jnp.sum(net(params, obs) * cotangent)))
    assert_gradients_match(grad(state.params, index), grad(state.params, one_hot))


@pytest.mark.parametrize("agent_name", COMPACT_AGENTS)
def test_the_td_loss_gradient_is_the_one_hot_one(agent_name):
    setup = compact_setup(agent_name)
    agent, width = setup.agent, setup.env.one_hot_width
    hp = hparams_of(setup)
    state = agent.init(jax.random.key(0), width, hp)
    rng = np.random.default_rng(7)
    obs = jnp.asarray(rng.integers(0, width, 32), jnp.int32)
    next_obs = jnp.asarray(np.r_[rng.integers(0, width, 28), [width] * 4], jnp.int32)
    batch = agents.Batch(
        obs,
        jnp.asarray(rng.integers(0, 2, 32), jnp.int32),
        jnp.asarray(rng.normal(size=32), jnp.float32),
        next_obs,
        jnp.asarray(rng.random(32) < 0.2),
    )
    as_rows = batch._replace(
        obs=jax.nn.one_hot(obs, width), next_obs=jax.nn.one_hot(next_obs, width)
    )
    grad = jax.jit(jax.value_and_grad(agent.td_loss))
    key = jax.random.key(3)
    (loss, by_index), (loss_rows, by_rows) = (
        grad(state.params, state, hp, b, key) for b in (batch, as_rows)
    )
    assert abs(float(loss) - float(loss_rows)) <= 1e-6 * abs(float(loss_rows))
    assert_gradients_match(by_index, by_rows)


def test_the_first_layer_keeps_dense_params_and_init():
    """The lookup layer's params are nn.Dense's: names, shapes and initial values."""
    from flax import linen as nn

    from ipblr_jax.networks import OneHotDense

    obs = jnp.zeros((36,))
    dense = nn.Dense(16).init(jax.random.key(4), obs)
    lookup = OneHotDense(16, 36).init(jax.random.key(4), obs)
    chex.assert_trees_all_equal(dense, lookup)
    plain = Setup.make(config("CartPole", **PROBE | {"max_steps_in_episode": 50}))
    assert plain.agent.module.one_hot_width is None  # other envs: nn.Dense, unchanged


def test_the_state_at_size_50_is_small():
    for agent in ("dqn", "ipblr"):
        static = make_config("DeepSea", agent, size=50, buffer_size=10_000)
        parts = state_bytes_per_point(static, default_hparams(agent))
        assert parts["total"] < 20 * 2**20, parts
        assert parts["buffer"] == 10_000 * (4 + 4 + 4 + 4 + 1)  # 2 indices, a, r, done


def test_seed_mapping_run_is_key_clean():
    static = config("DeepSea", "dqn", size=4, **DEEPSEA)
    # one block (dqn's is fixed), with an evaluation at its end
    steps, every = static.warmup + static.block_steps, static.block_steps
    hp = (default_hparams("dqn"),)
    spec = RunSpec(static, hp, seeds=1, steps=steps, eval_every=every)
    with jax.debug_key_reuse(True):
        run = Run(spec)
        run.run()
    assert list(run.history.eval_step) == [steps]


def test_first_run_finds_the_first_of_k_passes_in_a_row():
    assert first_run([True, False, True, True, True, False], 3) == 2
    assert first_run([True, True, False, True, True], 3) is None
    assert first_run([True] * 5, 5) == 0
    assert first_run([], 1) is None


def test_the_authors_learning_time_on_hand_made_tests():
    """A greedy test every 10 episodes of 7 steps: a pass at tests 1 and 3 to 12
    (10 in a row from test 3), so the learning time is the episodes before test 3;
    a miss inside the window moves it to the next 10 in a row; 9 in a row do not
    solve."""
    steps = 70 * np.arange(14) + 7  # after a warm-up episode: 1, 11, 21, ... episodes
    returns = np.array([0, 0.99, 0, *([0.99] * 10), -0.01])
    assert authors_learning_time(returns, steps, 7) == 31
    broken = returns.copy()
    broken[6] = -0.01
    assert authors_learning_time(broken, steps, 7) is None
    assert authors_learning_time(returns[:12], steps[:12], 7) is None
    assert authors_learning_time([0.4] * 10 + [0.5] * 10, np.arange(20) * 10, 10) == 10


@pytest.mark.parametrize("tests, chunks", [(0, 1), (3, 3)])
def test_the_stop_also_waits_for_greedy_tests_in_a_row(tests, chunks):
    """Probe-OneStep pays 1 every episode, so every seed solves by bsuite's rule at
    the first chunk end and passes the greedy test at every evaluation (one each
    chunk here): with ``solve_tests=3`` the run stops once 3 tests in a row have
    passed, at the third chunk's end."""
    static = config("Probe-OneStep", "dqn", **PROBE)
    spec = RunSpec(
        static,
        (default_hparams("dqn"),),
        seeds=2,
        steps=static.warmup + 5 * static.block_steps,
        episodes=0,
        solve_return=0.5,
        solve_tests=tests,
        eval_every=static.block_steps,
        chunk_blocks=1,
    )
    run = Run(spec)
    run.run()
    assert run.steps_done == static.warmup + chunks * static.block_steps
    with pytest.raises(ValueError, match="solve_tests needs solve_return"):
        dataclasses.replace(spec, solve_return=None, solve_tests=1)
