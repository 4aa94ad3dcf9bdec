"""The training program.

Probes with known Q, seeds, devices, recompiles, smoke matrix.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import xla_flags

from ipblr_jax import agents, posterior_covariance, replay
from ipblr_jax.agents.blr_head import HeadMetrics
from ipblr_jax.config import AGENTS, StaticConfig, default_hparams, make_config
from ipblr_jax.harness.program import build_program
from ipblr_jax.harness.runner import Run, RunSpec
from ipblr_jax.train import Setup

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

TINY = dict(
    hidden=16,
    feature_dim=8,
    buffer_size=512,
    batch_size=16,
    warmup=64,
    eval_episodes=2,
    max_steps_in_episode=50,
)
BLR_TINY = dict(blr_size=64, blr_every=64)  # the BLR head's own options
BLR_AGENTS = ("ipblr", "bdqn")


def tiny(env_id="CartPole-v1", agent="ipblr", **changes) -> StaticConfig:
    own = BLR_TINY if agent in BLR_AGENTS else {}
    return make_config(env_id, agent, **{**TINY, **own, **changes})


def hparams(agent="ipblr", **values):
    return default_hparams(agent, **values)


def tiny_steps(static, blocks: int) -> int:
    """The budget of ``blocks`` blocks after the warm-up."""
    return static.warmup + blocks * static.block_steps


DEFAULT_HPARAMS = (hparams(),)


def run_tiny(static, points=None, seeds=2, steps=320, **kwargs) -> Run:
    points = points or (hparams(static.agent),)
    run = Run(
        RunSpec(
            static, tuple(points), seeds=seeds, steps=steps, eval_every=10**9, **kwargs
        )
    )
    run.run()
    return run


def point_state(run: Run, point: int):
    return jax.tree.map(lambda x: x[point], run.state)


# ----------------------------------------------------------------------------- probes

PROBE = dict(
    hidden=16,
    feature_dim=16,
    buffer_size=2000,
    batch_size=32,
    warmup=200,
    eval_episodes=2,
    max_steps_in_episode=10,
)
PROBE_OWN = {
    "ipblr": dict(blr_size=200, blr_every=200),
    "dqn": dict(eps_decay_steps=500.0),
}


@pytest.mark.parametrize("agent", ["dqn", "ipblr"])
@pytest.mark.parametrize("env_id", ["Probe-OneStep", "Probe-TwoStep"])
def test_probe_q_values(agent, env_id):
    gamma = 0.9
    static_own = PROBE_OWN[agent] if agent == "ipblr" else {}
    static = make_config(env_id, agent, **PROBE, **static_own)
    traced = PROBE_OWN[agent] if agent == "dqn" else {}
    hp = hparams(agent, lr=3e-3, gamma=gamma, **traced)
    steps = 4000 if agent == "ipblr" else tiny_steps(static, 2)
    run = run_tiny(static, (hp,), seeds=2, steps=steps, episodes=0)
    agent = agents.make_agent(static, 2)
    length = 1 if env_id == "Probe-OneStep" else 2
    observations = jnp.eye(length)
    truth = gamma ** (length - 1 - np.arange(length))  # Q(s_k, .) for both actions
    for point in range(2):
        state = point_state(run, point).agent
        q = agent.greedy_q(state, observations)
        np.testing.assert_allclose(q, np.repeat(truth[:, None], 2, 1), atol=0.1)
        if static.agent == "ipblr":  # (``agent`` is the agent object by now)
            # the posterior predictive variance at the probe states shrinks from
            # the prior's
            phi = agent.module.apply(state.params, observations)  # [S, D]
            prior_var = hp.options.sigma**2 * jnp.sum(phi**2, -1)
            cov = posterior_covariance(state.posterior)  # [A, D, D]
            post_var = jnp.einsum("sd,ade,se->as", phi, cov, phi)
            assert jnp.all(post_var < 1e-2 * prior_var)


# ----------------------------------------------------------------------------- seeds


@pytest.fixture(scope="module")
def ipblr_runs():
    static = tiny()
    return run_tiny(static), run_tiny(static), static


def test_same_seed_is_bitwise_equal(ipblr_runs):
    first, second, _ = ipblr_runs
    a, b = first.metrics(), second.metrics()
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_different_seeds_differ(ipblr_runs):
    run, _, static = ipblr_runs
    program = build_program(static, run.spec.blocks_per_chunk, run.sharding.mesh)
    assert isinstance(program.setup, Setup)
    init = program.init(run.point_hparams(), run.point_keys())
    kernels = [leaf for leaf in jax.tree.leaves(init.agent.params) if leaf.ndim == 3]
    assert len(kernels) == 2  # biases start at zero for every seed; kernels must not
    assert all(not np.array_equal(leaf[0], leaf[1]) for leaf in kernels)
    metrics = run.metrics()
    returns = metrics["episode_return"][0]
    assert not np.array_equal(returns[0], returns[1], equal_nan=True)
    assert not np.array_equal(metrics["beta"][0, 0], metrics["beta"][0, 1])
    other = Run(
        RunSpec(static, DEFAULT_HPARAMS, seeds=2, seed=1, steps=320, eval_every=10**9)
    )
    other.run()
    assert not np.array_equal(other.metrics()["beta"], metrics["beta"])


def test_new_hyperparameters_do_not_recompile(ipblr_runs):
    _, _, static = ipblr_runs
    first = ipblr_runs[0].metrics()
    run = run_tiny(static, (hparams(sigma=0.3, beta=5.0, lr=1e-3, gamma=0.9),))
    assert run.compile_s == 0.0, "a new hyperparameter value recompiled the program"
    # and the new values reach the program: not a cached result of the old ones
    assert not np.array_equal(run.metrics()["beta"], first["beta"])
    assert not np.array_equal(run.metrics()["loss"], first["loss"])


def test_sweep_is_one_call_with_points_in_order(ipblr_runs):
    first, _, static = ipblr_runs
    sweep = run_tiny(static, (hparams(beta=0.5), hparams()), seeds=2)
    metrics = sweep.metrics()
    assert metrics["beta"].shape[:2] == (2, 2)
    # point (h=1, s) is the same computation as the single-point run's seed s
    np.testing.assert_array_equal(metrics["beta"][1], first.metrics()["beta"][0])
    assert not np.array_equal(metrics["beta"][0], metrics["beta"][1])


def test_key_reuse_is_clean():
    static = tiny(feature_dim=4)
    with jax.debug_key_reuse(True):
        run_tiny(static, seeds=1, steps=128)


def test_an_episode_budget_met_in_the_warmup_still_trains_one_chunk():
    # 64 warm-up steps hold at least 12 episodes of 5 steps: the budget of 2 episodes
    # is met before any learning, and the run still trains and reports its blocks
    run = run_tiny(tiny(max_steps_in_episode=5), seeds=1, steps=320, episodes=2)
    assert run.chunks_done == 1
    metrics = run.metrics()
    assert metrics["failed"].shape[:2] == (1, 1)
    assert np.isfinite(metrics["loss"]).any()


# --------------------------------------------------------------------------- gymnax 1.0


def test_truncation_bootstraps_from_final_observation():
    static = tiny(max_steps_in_episode=5, warmup=64)
    run = Run(RunSpec(static, DEFAULT_HPARAMS, seeds=1, steps=128, eval_every=10**9))
    run.start()
    buffer = jax.tree.map(lambda x: np.asarray(x[0]), run.state.buffer)
    steps = np.arange(64)
    boundary = (steps + 1) % 5 == 0
    assert not buffer.terminated[:64].any()  # CartPole does not fall within 5 steps
    # within an episode, s_{t+1} is the next row's s_t; at a truncation it is the
    # final observation, not the reset one
    np.testing.assert_array_equal(
        buffer.next_obs[:63][~boundary[:63]], buffer.obs[1:64][~boundary[:63]]
    )
    assert not np.allclose(
        buffer.next_obs[:63][boundary[:63]], buffer.obs[1:64][boundary[:63]]
    )
    episodes = run.history.episodes[0]
    assert [length for _, _, length in episodes] == [5] * 12


# ----------------------------------------------------------------------------- devices


def test_two_devices_match_one(ipblr_runs, tmp_path):
    """Sharded over 2 host devices (a subprocess), the run matches the 1-device run
    where it can: the warm-up bit for bit, the first BLR update to float32 rounding.

    Not bit for bit after that: XLA:CPU compiles other kernels for another device count
    and batch size (and LAPACK runs one matrix at a time with several devices). Their
    rounding is enough to flip the sign of an eigenvector of the first posterior (seen
    on an AMD EPYC: two of seed 0's, for one action), and a Thompson draw maps the same
    normal noise through those eigenvectors, so the two runs draw other weights and part
    from the first learning block on (there, seed 0's first-block loss differed by 1.6%
    while seed 1's agreed to 1e-7). Both draws are from the same posterior. Bitwise
    determinism holds for a fixed device count (docs/command.md, "Determinism").
    """
    run, _, static = ipblr_runs
    assert jax.local_device_count() == 1
    script = f"""
import json, numpy as np, jax
from ipblr_jax.config import default_hparams, static_from_dict
from ipblr_jax.harness.runner import Run, RunSpec
assert jax.local_device_count() == 2
static = static_from_dict(json.loads({json.dumps(json.dumps(static.to_dict()))}))
hparams = (default_hparams("ipblr"),)
run = Run(RunSpec(static, hparams, seeds=2, steps=320, eval_every=10**9))
np.savez({str(tmp_path / "two.npz")!r}, **run.run())
"""
    env = {**os.environ, "XLA_FLAGS": xla_flags(2)}
    subprocess.run(
        [sys.executable, "-c", script], check=True, env=env, cwd=ROOT, timeout=300
    )
    two = np.load(tmp_path / "two.npz")
    one = run.metrics()
    assert one.keys() == set(two.files)
    # The runs may end different numbers of episodes once they part: compare the
    # episodes both recorded, of which those ending in the warm-up are the same.
    common = min(one["episode_return"].shape[-1], two["episode_return"].shape[-1])
    count = np.minimum(one["episode_count"], two["episode_count"])[..., None]
    warm = [
        (np.arange(common) < count)
        & (r["episode_end_step"][..., :common] <= static.warmup)
        for r in (one, two)
    ]
    np.testing.assert_array_equal(warm[0], warm[1])
    assert warm[0].sum(-1).min() >= 1  # every point ends an episode in the warm-up
    for name in ("episode_return", "episode_length", "episode_end_step"):
        np.testing.assert_array_equal(
            one[name][..., :common][warm[0]], two[name][..., :common][warm[0]], name
        )
    # The first BLR update fits the warm-up's data with the initial torso: every one
    # of its metrics agrees to float32 rounding (seen: under 2e-6).
    for name in HeadMetrics._fields:
        if name != "failed":
            np.testing.assert_allclose(
                one[name][..., 0], two[name][..., 0], rtol=1e-4, err_msg=name
            )
    for key in one:
        assert one[key].shape[:2] == two[key].shape[:2] or key.endswith("_step"), key


def test_points_take_the_fewest_devices_that_keep_the_load():
    """5 seeds on 16 devices train 5 points, not 16: the point axis is sharded over
    ``ceil(P / ceil(P / devices))`` devices, with as many points on each as all 16
    would hold, so that padding appears only where the points do not divide."""
    script = """
import jax
from ipblr_jax.harness.program import point_sharding
assert jax.device_count() == 16
for points, devices, padded in (
    (1, 1, 1), (5, 5, 5), (16, 16, 16), (17, 9, 18), (20, 10, 20), (33, 11, 33),
):
    sharding, pad = point_sharding(points)
    assert (sharding.mesh.size, pad) == (devices, padded), (points, sharding, pad)
    assert list(sharding.mesh.devices) == jax.devices()[:devices]
print("ok")
"""
    env = {**os.environ, "XLA_FLAGS": xla_flags(16)}
    done = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=ROOT,
        timeout=120,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0 and done.stdout.strip() == "ok", done.stderr


# ----------------------------------------------------------------------------- smoke


# Every agent on the two kinds of input: Acrobot (dense observations, 3 actions) and
# DeepSea (one-hot observations held as indices, 2 actions); CartPole and MountainCar,
# whose differences from Acrobot (observation width, episode limit) are the env's and
# not the agent's, with one agent each (CartPole runs in most other tests too).
SMOKE = [
    *[(agent, env) for env in ("Acrobot-v1", "DeepSea-bsuite") for agent in AGENTS],
    ("ipblr", "CartPole-v1"),
    ("dqn", "MountainCar-v0"),
]


@pytest.mark.parametrize("agent, env_id", SMOKE)
def test_smoke_matrix(agent, env_id):
    own = dict(blr_size=32, blr_every=32) if agent in BLR_AGENTS else {}
    static = tiny(
        env_id,
        agent,
        feature_dim=4,
        hidden=8,
        buffer_size=256,
        warmup=32,
        batch_size=8,
        **own,
    )
    run = run_tiny(static, seeds=2, steps=tiny_steps(static, 2))
    metrics = run.metrics()
    assert metrics["loss"].shape == (1, 2, 2)
    assert np.all(np.isfinite(metrics["loss"]))
    assert metrics["eval_return"].shape == (1, 2, 1)
    assert np.all(np.isfinite(metrics["eval_return"]))
    if agent in BLR_AGENTS:
        for key in (
            "beta",
            "mse_prior",
            "mse_last",
            "trace",
            "kl_posterior_prior",
            "kl_predictive",
        ):
            assert np.all(np.isfinite(metrics[key])), key
        assert metrics["failed"].sum() == 0
    else:  # an agent that never refits records no refit metrics
        assert not set(HeadMetrics._fields) & set(metrics)
    json.dumps({k: v.tolist() for k, v in metrics.items()})  # plain arrays, no objects


# ----------------------------------------------------------------------------- guards


@pytest.mark.parametrize("feature_dim", [2, 512])
@pytest.mark.parametrize(
    "beta_rule, points",
    [
        ("paper", (hparams(sigma=1e-3), hparams(sigma=1e3))),
        ("fixed", (hparams(beta=1e-3), hparams(beta=1e8))),
    ],
)
def test_stress_settings_run_without_failure(feature_dim, beta_rule, points):
    static = tiny(feature_dim=feature_dim, activation="tanh", beta_rule=beta_rule)
    run = run_tiny(static, points, seeds=1, steps=256)
    metrics = run.metrics()
    assert metrics["failed"].sum() == 0
    for key in ("loss", "beta", "mse_last", "trace", "kl_posterior_prior"):
        assert np.all(np.isfinite(metrics[key])), key


def test_non_finite_blr_update_keeps_the_previous_posterior():
    static = tiny(feature_dim=4)
    agent = agents.make_agent(static, 2)
    hp = hparams().as_arrays()
    state = agent.init(jax.random.key(0), 4, hp)
    posterior = state.posterior._replace(mean=state.posterior.mean + 0.5)
    state = state._replace(posterior=posterior, beta=jnp.float32(2.0))
    rows = static.options.blr_size
    batch = agents.Batch(
        obs=jnp.ones((rows, 4)),
        action=jnp.arange(rows) % 2,
        reward=jnp.full(rows, jnp.nan),  # a poisoned training set
        next_obs=jnp.ones((rows, 4)),
        terminated=jnp.zeros(rows, bool),
    )
    new, metrics = agent.head_update(state, hp, batch)
    assert int(metrics.failed) == 1
    assert float(new.beta) == 2.0
    for kept, old in zip(new.posterior, posterior, strict=True):
        np.testing.assert_array_equal(kept, old)
    good = batch._replace(reward=jnp.ones(rows))
    new, metrics = agent.head_update(state, hp, good)
    assert int(metrics.failed) == 0
    assert not np.array_equal(new.posterior.mean, posterior.mean)


@pytest.mark.parametrize("agent", list(agents.FAMILIES))
def test_make_agent_is_the_one_switch(agent):
    """Every family through the protocol alone: ``make_agent`` gives the family's own
    agent and ``init`` its own state; after ``init_draw``, Q-values ``[A]``, an
    exploring action and a greedy action, each an int32 in ``[0, A)``."""
    static = tiny(agent=agent, feature_dim=4)
    made = agents.make_agent(static, 2)
    family = agents.FAMILIES[agent]
    assert type(made) is type(family.make(static, 2, None))
    hp = hparams(agent).as_arrays()
    state = made.init(jax.random.key(1), 4, hp)
    assert type(state) is type(made.init(jax.random.key(2), 4, hp))
    state, _ = made.init_draw(state, jax.random.key(4))  # the held draw, if any
    obs = jnp.linspace(-1, 1, 4)
    assert made.greedy_q(state, obs).shape == (2,)
    for action in (
        made.act(state, hp, jnp.int32(0), jax.random.key(3), obs),
        made.greedy_action(state, jax.random.key(3), obs),
    ):
        assert action.dtype == jnp.int32 and 0 <= int(action) < 2


@pytest.mark.parametrize("agent", ["ipblr", "bdqn"])
def test_a_blr_agents_values_follow_its_posterior_mean(agent):
    static = tiny(agent=agent, feature_dim=4)
    made = agents.make_agent(static, 2)
    state = made.init(jax.random.key(1), 4, hparams(agent).as_arrays())
    obs = jnp.linspace(-1, 1, 4)
    same = made.q_values(state, state.params, obs)
    shifted = state.posterior._replace(mean=state.posterior.mean + 1.0)
    moved = made.q_values(state._replace(posterior=shifted), state.params, obs)
    assert not np.allclose(moved, same)


@pytest.mark.parametrize("agent, noisy", [("noisynet", True), ("dqn", False)])
def test_only_noisynet_values_depend_on_a_noise_key(agent, noisy):
    static = tiny(agent=agent, feature_dim=4)
    made = agents.make_agent(static, 2)
    state = made.init(jax.random.key(1), 4, hparams(agent).as_arrays())
    obs = jnp.linspace(-1, 1, 4)
    same = made.q_values(state, state.params, obs)
    drawn = made.q_values(state, state.params, obs, jax.random.key(2))
    assert (not np.allclose(drawn, same)) == noisy


def test_bootdqn_greedy_values_are_its_ensemble_mean():
    static = tiny(agent="bootdqn", feature_dim=4)
    made = agents.make_agent(static, 2)
    state = made.init(jax.random.key(1), 4, hparams("bootdqn").as_arrays())
    obs = jnp.linspace(-1, 1, 4)
    members = made.member_q_values(state.params, state.prior_params, obs)
    assert members.shape == (static.options.ensemble_size, 2)
    np.testing.assert_allclose(made.greedy_q(state, obs), members.mean(0))


def test_training_set_larger_than_the_filled_buffer_fits_only_filled_rows():
    """blr_size > filled (the reference BDQN's 10 x M before the buffer holds it): the
    unfilled rows are drawn but masked, so the fit equals the fit on the filled rows."""
    static = tiny(agent="bdqn", feature_dim=4, blr_size=32, buffer_size=64)
    rng = np.random.default_rng(0)
    filled = 20
    buffer = agents.Batch(
        obs=jnp.asarray(rng.normal(size=(64, 4)), jnp.float32),
        action=jnp.asarray(rng.integers(0, 2, 64), jnp.int32),
        reward=jnp.asarray(rng.normal(size=64), jnp.float32),
        next_obs=jnp.asarray(rng.normal(size=(64, 4)), jnp.float32),
        terminated=jnp.zeros(64, bool),
    )
    batch, valid = replay.sample_training_set(buffer, filled, jax.random.key(1), 32)
    assert int(valid.sum()) == filled
    np.testing.assert_array_equal(  # every filled row once, no unfilled row kept
        np.sort(np.asarray(batch.reward)[np.asarray(valid)]),
        np.sort(np.asarray(buffer.reward[:filled])),
    )
    agent = agents.make_agent(static, 2)
    hp = hparams("bdqn", sigma=1.0, beta=10.0).as_arrays()
    state = agent.init(jax.random.key(0), 4, hp)
    masked, _ = agent.head_update(state, hp, batch, valid)
    exact, _ = agent.head_update(state, hp, jax.tree.map(lambda b: b[:filled], buffer))
    for a, b in zip(masked.posterior, exact.posterior, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_target_period_copies_on_its_schedule_only():
    """target_period=k: theta^- equals theta right after steps k, 2k, ... and lags
    between them; null keeps the paper's copy at episode ends."""
    static = tiny(agent="dqn", target_period=7, warmup=16, max_steps_in_episode=500)
    setup = Setup.make(static)
    hp = hparams("dqn", lr=1e-2).as_arrays()
    from ipblr_jax.train import init_state, train_step

    state = init_state(setup, hp, jax.random.key(0))
    step = jax.jit(lambda s: train_step(setup, hp, s, learn=True))
    copies = []
    for t in range(1, 22):
        state, _ = step(state)
        same = all(
            bool(jnp.array_equal(a, b))
            for a, b in zip(
                jax.tree.leaves(state.agent.params),
                jax.tree.leaves(state.agent.target_params),
                strict=True,
            )
        )
        copies.append(t) if same else None
    assert copies == [7, 14, 21]
    with pytest.raises(ValueError, match="target_period must be an integer >= 1"):
        tiny(target_period=0)


def test_first_seed_continues_the_seed_stream():
    """A run with first_seed=1 and 1 seed is seed 1 of a 2-seed run: the same episodes;
    the BLR numbers to float32 rounding (XLA picks other kernels for another batch of
    points, as for another device count)."""
    static = tiny()
    both = run_tiny(static, seeds=2).metrics()
    second = run_tiny(static, seeds=1, first_seed=1).metrics()
    count = both["episode_count"][0, 1]
    assert second["episode_count"][0, 0] == count
    np.testing.assert_array_equal(
        second["episode_return"][0, 0, :count], both["episode_return"][0, 1, :count]
    )
    first = both["episode_return"][0, 0, : both["episode_count"][0, 0]]
    assert not np.array_equal(first[:count], second["episode_return"][0, 0, :count])
    np.testing.assert_allclose(second["beta"][0, 0], both["beta"][0, 1], rtol=1e-5)


# ----------------------------------------------------------------------------- draw


def test_episode_draw_holds_the_noise_for_an_episode():
    """draw=episode: every action of an episode is greedy w.r.t. the one Thompson
    draw its key gives, ``w = m' + V (stddev * z)``; the key changes at each episode
    end and only there. (A fresh draw every step would break the first assert on
    about half the steps.)"""
    from ipblr_jax.blr_posterior import thompson_sample
    from ipblr_jax.train import init_state, train_step

    static = tiny(agent="bdqn", draw="episode", max_steps_in_episode=5, warmup=16)
    setup = Setup.make(static)
    hp = hparams("bdqn", sigma=3.0).as_arrays()
    state = init_state(setup, hp, jax.random.key(0))
    step = jax.jit(lambda s: train_step(setup, hp, s, learn=True))
    keys, dones = [], []
    for t in range(23):
        before = state
        state, metrics = step(state)
        held = before.agent.draw_key
        w = thompson_sample(held, before.agent.posterior)  # [A, D]
        phi = setup.agent.module.apply(before.agent.params, before.obs)  # [D]
        assert int(state.buffer.action[t]) == int(jnp.argmax(w @ phi)), t
        keys.append(np.asarray(jax.random.key_data(held)))
        dones.append(bool(metrics.done))
    assert sum(dones) == 4  # truncated every 5 steps
    for t in range(len(keys) - 1):
        held = np.array_equal(keys[t], keys[t + 1])
        assert held != dones[t], t
    assert len({k.tobytes() for k in keys}) == 5  # a new draw for every episode


def test_step_draw_keeps_the_state_and_the_checkpoint_layout():
    """draw=step (the default) adds nothing to the state; draw=episode adds the
    agent's held key and nothing else."""
    step_names = run_tiny(tiny(feature_dim=4), seeds=1, steps=128).snapshot().keys()
    assert not [n for n in step_names if "draw_key" in n]
    episode = run_tiny(tiny(feature_dim=4, draw="episode"), seeds=1, steps=128)
    extra = set(episode.snapshot()) - set(step_names)
    assert extra == {"state/agent/draw_key"}


@pytest.mark.parametrize("agent", ["ipblr", "noisynet"])
def test_episode_draw_resumes_bit_exact(agent):
    """A draw=episode run snapshotted after one chunk and restored into a fresh run
    ends bitwise equal to the uninterrupted one: the held key is saved."""
    static = tiny(agent=agent, draw="episode", feature_dim=4)
    blocks = 4 if agent == "ipblr" else 2  # noisynet's blocks are 2000 steps
    spec = RunSpec(
        static,
        (hparams(agent),),
        seeds=2,
        steps=tiny_steps(static, blocks),
        eval_every=10**9,
        chunk_blocks=1,
    )
    whole = Run(spec)
    whole.run()
    part = Run(spec)
    part.start()
    part.run_chunk()
    assert not part.finished  # the other blocks run after the restore
    resumed = Run(spec)
    resumed.restore(part.snapshot())
    resumed.run()
    a, b = whole.metrics(), resumed.metrics()
    assert a.keys() == b.keys()
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_episode_draw_key_reuse_is_clean():
    with jax.debug_key_reuse(True):
        run_tiny(tiny(feature_dim=4, draw="episode"), seeds=1, steps=128)


def test_draw_is_checked():
    with pytest.raises(ValueError, match="draw must be one of step, episode"):
        tiny(draw="block")
    with pytest.raises(ValueError, match="draw does not apply to agent dqn"):
        tiny(agent="dqn", draw="episode")
    with pytest.raises(ValueError, match="draw does not apply to agent bootdqn"):
        tiny(agent="bootdqn", draw="step")
