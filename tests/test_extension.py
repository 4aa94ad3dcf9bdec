"""The extension path: a family defined here, outside the library, trains through
``make_train`` and through the command with no edit to ``ipblr_jax/``.

The family is a uniform random-action agent that counts its env steps and its
episodes in its own state: the least a family needs (its options, its state, how it
acts and its update), registered with one line in :data:`ipblr_jax.agents.FAMILIES`.
"""

from __future__ import annotations

import dataclasses
import json
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from experiments.command import run as command
from ipblr_jax import agents, make_config, make_train
from ipblr_jax.agents import Agent, AgentOptions, Family, NoHParams
from ipblr_jax.config import default_hparams


@dataclasses.dataclass(frozen=True)
class RandomOptions(AgentOptions):
    """The random agent's static options: none of its own."""


class RandomState(NamedTuple):
    """The random agent's own state: what it has counted."""

    steps: jax.Array  # [] int32
    episodes: jax.Array  # [] int32


@dataclasses.dataclass(frozen=True)
class RandomAgent(Agent):
    """Acts uniformly at random; learns nothing; counts its steps and episodes."""

    def init(self, key, obs_dim, hp) -> RandomState:
        del key, obs_dim, hp
        return RandomState(jnp.zeros((), jnp.int32), jnp.zeros((), jnp.int32))

    def init_optimizer(self, state, hp):
        del state, hp
        return ()  # no optimiser

    def q_values(self, state, params, obs, key=None):
        del state, params, key
        return jnp.zeros((*jnp.shape(obs)[:-1], self.num_actions))

    def greedy_q(self, state, obs):
        return self.q_values(state, None, obs)

    def act(self, state, hp, step, key, obs):
        del state, hp, step, obs
        return jax.random.randint(key, (), 0, self.num_actions, jnp.int32)

    def update(self, state, opt_state, hp, key, step, learn):
        del hp, learn
        counted = RandomState(
            state.steps + 1, state.episodes + step.done.astype(jnp.int32)
        )
        return counted, opt_state, key, jnp.zeros(())


def make(static, num_actions, one_hot_width) -> RandomAgent:
    del one_hot_width
    return RandomAgent(static, None, num_actions)


RANDOM = Family(RandomOptions, NoHParams, make, doc="uniform random actions")


@pytest.fixture
def registered(monkeypatch):
    """The random family in the registry for one test: its one line."""
    monkeypatch.setitem(agents.FAMILIES, "random", RANDOM)


def test_a_new_family_trains_through_make_train(registered):
    """Its own state comes back counted: every env step once, every episode end once,
    whatever the budget (400 steps is less than one block of 2,000)."""
    del registered
    config = make_config("CartPole", "random", warmup=64, buffer_size=256)
    train = jax.jit(jax.vmap(make_train(config, 400), in_axes=(0, None)))
    hp = jax.tree.map(jnp.float32, default_hparams("random"))
    out = train(jax.random.split(jax.random.key(0), 2), hp)
    steps = np.concatenate(
        [out.warmup.done, out.blocks.steps.done.reshape(2, -1)], axis=1
    )
    assert steps.shape == (2, 400)
    np.testing.assert_array_equal(out.state.agent.steps, [400, 400])
    np.testing.assert_array_equal(out.state.agent.episodes, steps.sum(axis=1))
    assert not np.array_equal(steps[0], steps[1])  # the seeds act apart
    # A random policy on CartPole: short episodes, each reward 1 a step.
    lengths = out.blocks.steps.episode_length[out.blocks.steps.done]
    assert 5 <= lengths.mean() <= 50


def test_a_new_family_trains_through_the_command(registered, tmp_path, capsys):
    """``python -m experiments.run agent=random``: the folder's summary and metrics,
    its episodes those of a random policy, and no refit metrics."""
    del registered
    out = tmp_path / "random"
    words = [
        "env=CartPole",
        "agent=random",
        "seeds=2",
        "steps=600",
        "episodes=0",
        "warmup=64",
        "buffer_size=256",
        f"out={out}",
    ]
    assert command.main(words) == 0, capsys.readouterr().err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["points"][0]["steps"]["mean"] == 600
    with np.load(out / "metrics.npz") as data:
        names = set(data.files)
        counts = data["episode_count"]
        lengths = data["episode_length"]
    assert "beta" not in names and counts.shape == (1, 2)
    assert np.all(counts > 10)
    assert 5 <= lengths[lengths > 0].mean() <= 50


@dataclasses.dataclass(frozen=True)
class MarkedOptions(AgentOptions):
    """A static option that no library family has."""

    marker: int = 0


def test_a_new_familys_own_option_reaches_its_config(monkeypatch):
    """A family registered after import: its own key is routed to its group, not
    dropped, and a key it does not have is refused naming it."""
    marked = Family(MarkedOptions, NoHParams, make, doc="random, with a marker")
    monkeypatch.setitem(agents.FAMILIES, "marked", marked)
    config = make_config("CartPole", "marked", marker=7, warmup=64)
    assert config.options == MarkedOptions(marker=7)
    with pytest.raises(ValueError, match="^sigma does not apply to agent marked"):
        make_config("CartPole", "marked", sigma=1.0)
