"""DeepSea (bsuite) as gymnax >= 1.0 ships it: pinned by hand-played episodes.

Before gymnax 1.0 the env was broken: with a fixed action map, always pressing one
action solved it. These tests play it by hand under the action map, check that the map
is fixed across resets and the same for every seed (bsuite's single mapping seed), and
run the size through the config and the command line.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments import plan
from ipblr_jax import envs
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.runner import Run, RunSpec

SIZE = 6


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


def test_size_is_a_static_field_with_clear_errors():
    static = StaticConfig(env_id="DeepSea", size=SIZE)
    assert (static.env_id, static.size, static.max_steps_in_episode) == (
        "DeepSea-bsuite",
        SIZE,
        SIZE,
    )
    assert StaticConfig(env_id="DeepSea").size == 8  # gymnax's own default
    assert StaticConfig().size is None
    with pytest.raises(ValueError, match="size applies to DeepSea-bsuite only"):
        StaticConfig(size=10)
    with pytest.raises(ValueError, match=r"must be an integer in \[2, 100\], got 1"):
        StaticConfig(env_id="DeepSea", size=1)
    words = ["env=DeepSea", "size=[4,6]", "episodes=50", "warmup=100", "blr_every=100"]
    runs = plan.parse_plan(words + ["blr_size=100"]).runs
    assert [(r.label, r.static.size, r.spec.steps) for r in runs] == [
        ("ipblr size=4", 4, 200),
        ("ipblr size=6", 6, 300),
    ]


def test_a_short_run_on_deepsea_flattens_the_grid():
    static = StaticConfig(
        env_id="DeepSea",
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
    run = Run(RunSpec(static, (HParams(),), seeds=2, steps=96, eval_every=10**9))
    metrics = run.run()
    assert run.program.setup.env.obs_dim == 16
    assert np.all(metrics["episode_length"][metrics["episode_length"] > 0] == 4)
    returns = metrics["episode_return"][np.isfinite(metrics["episode_return"])]
    assert np.all((returns <= 0.99 + 1e-6) & (returns >= -0.01 - 1e-6))
    assert np.all(np.isfinite(metrics["loss"])) and metrics["blr_failures"].sum() == 0
    assert jnp.asarray(run.state.buffer.obs).shape[-1] == 16


def test_learning_time_is_bsuites_rule_by_hand():
    from ipblr_jax.history import learning_time

    # bad fractions: 1, 1, 2/3 -> first below 0.9 at episode 3
    assert learning_time([0, 0, 0.99, 0.99], 0.5) == 3
    # 10 bad then good: fraction 10/11 = 0.909 >= 0.9, 10/12 = 0.833 < 0.9
    assert learning_time([0] * 10 + [0.99] * 5, 0.5) == 12
    assert learning_time([0] * 50, 0.5) is None
    assert learning_time([], 0.5) is None


PROBE = dict(
    hidden=8,
    feature_dim=8,
    buffer_size=512,
    batch_size=16,
    blr_size=32,
    warmup=32,
    blr_every=32,
    eval_episodes=1,
    max_steps_in_episode=4,
)


@pytest.mark.parametrize("solve_return, stops_early", [(0.5, True), (2.0, False)])
def test_a_run_stops_once_every_seed_has_solved(solve_return, stops_early):
    """Probe-OneStep pays 1 every episode: every seed solves at its first episode, so
    the run stops at the first chunk end; a threshold no return reaches runs the
    whole budget (4 chunks)."""
    static = StaticConfig(env_id="Probe-OneStep", agent="dqn", **PROBE)
    spec = RunSpec(
        static,
        (HParams(),),
        seeds=2,
        steps=32 * 21,
        episodes=0,
        solve_return=solve_return,
        eval_every=10**9,
        chunk_blocks=5,
    )
    assert spec.num_chunks == 4
    run = Run(spec)
    metrics = run.run()
    first_chunk = static.warmup + 5 * static.blr_every
    assert run.steps_done == (first_chunk if stops_early else spec.total_steps)
    assert metrics["beta"].shape[:2] == (1, 2)
