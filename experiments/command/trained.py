"""Trained agents from a finished run folder: load them, then act with them (the
README's "Load a trained agent" shows how). A run keeps its final agents in its
checkpoint, ``[P, ...]``: each agent family's own state (params and target params;
with them a BLR head's posterior and beta, bootdqn's frozen priors), with the replay
buffer dropped at the end unless ``keep_buffer=true``.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from experiments.command import folder
from experiments.command.plan import RunPlan
from ipblr_jax.agents import Agent
from ipblr_jax.config import HParams
from ipblr_jax.harness.snapshot import agent_states
from ipblr_jax.train import Setup


@dataclasses.dataclass(frozen=True)
class TrainedAgent:
    """One point's final agent (a hyperparameter point and a seed) of a run folder.

    Attributes:
        label: the point's label, as in ``summary.json``.
        seed_index: ``s`` of ``fold_in(key(seed), s)``.
        hparams: the point's hyperparameters (``hparams.options``: the agent's own,
            e.g. ``hparams.options.sigma`` for ipblr).
        agent: the agent object (module, ``A``, its options).
        state: its family's own state (a NamedTuple: params and target params; a BLR
            head's posterior and beta; bootdqn's priors).
        obs_dim: the flattened observation size it takes.
    """

    label: str
    seed_index: int
    hparams: HParams
    agent: Agent
    state: Any
    obs_dim: int

    def q_values(self, obs: jax.Array) -> jax.Array:
        """Greedy values ``[..., A]`` for observations ``[..., obs_dim]``."""
        return self.agent.greedy_q(self.state, jnp.asarray(obs, jnp.float32))

    def greedy(self, obs: jax.Array) -> jax.Array:
        """The greedy action(s) ``[...]``: the posterior mean head for BLR agents."""
        return jnp.argmax(self.q_values(obs), axis=-1).astype(jnp.int32)

    def explore(self, key: jax.Array, obs: jax.Array, step: int | None = None):
        """The exploration policy's action ``[]`` for one observation ``[obs_dim]``:
        a Thompson draw (BLR agents), a noise draw (noisynet), the member the key
        draws (bootdqn), or epsilon-greedy at env step ``step`` (dqn; ``None``: the
        final epsilon, reached at ``eps_decay_steps``). An agent that holds its draw
        for an episode acts on ``key``'s (``Agent.hold``)."""
        hp = self.hparams.as_arrays()
        if step is None:
            step = getattr(hp.options, "eps_decay_steps", 0)
        obs = jnp.reshape(jnp.asarray(obs, jnp.float32), (-1,))
        state = self.agent.hold(self.state, key)
        return self.agent.act(state, hp, step, key, obs)


def load_agents(out: str | os.PathLike) -> list[TrainedAgent]:
    """Every point's trained agent in a run folder, in ``summary.json``'s order.

    Raises:
        ValueError: when ``out`` holds no finished or checkpointed run.
    """
    out = Path(out)
    if not (out / folder.CONFIG).is_file():
        raise ValueError(f"{out} holds no run (no {folder.CONFIG})")
    config = folder.saved_config(out)  # strict: a config of another schema is refused
    loaded = []
    for i, run_config in enumerate(config["runs"]):
        run = RunPlan.from_config(run_config)
        path = folder.checkpoint_path(out, i, len(config["runs"]))
        data, _ = folder.load_checkpoint(path)
        setup = Setup.make(run.static)
        stacked = agent_states(setup, data, run.spec.num_points)
        labels = run.point_labels()
        for p in range(run.spec.num_points):
            h, s = divmod(p, run.spec.seeds)
            state = jax.tree.map(lambda x, p=p: x[p], stacked)
            loaded.append(
                TrainedAgent(
                    labels[h],
                    run.spec.first_seed + s,
                    run.hparams[h],
                    setup.agent,
                    state,
                    setup.env.obs_dim,
                )
            )
    return loaded
