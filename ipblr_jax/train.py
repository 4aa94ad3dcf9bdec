"""The training program: Algorithm 1 as one jitted ``lax.scan``, vmapped over points.

A *point* is one (hyperparameter point, seed) pair; ``P = H * S`` points run in one
compiled call, sharded along the point axis over the devices.

Loop shape:

* ``warmup``: ``static.warmup`` env steps that act with the initial policy and fill the
  replay buffer, with no learning;
* a *block*: the agent's refit (for a BLR head Algorithm 2, between two scans, never
  under a ``lax.cond``; a no-op for the others) followed by ``setup.block_steps`` env
  steps, each with the agent's action, one env step, one write of the agent's buffer
  row and the agent's update (:meth:`ipblr_jax.agents.Agent.update`: its Adam steps,
  target copies, per-step posterior updates and held draws, all its own);
* a *chunk*: ``lax.scan`` over ``chunk_blocks`` blocks.

The loop knows no agent: it holds the agent's state, optimiser state and buffer rows
as opaque pytrees, and records what every agent reports (each episode's return and
length, the step's loss) and the refit's metrics, whatever their fields.

:func:`make_train` scans every block in one call, for a fixed budget of env steps:
``train(key, hparams)`` is pure, jittable and vmappable. The harness
(``ipblr_jax.harness.runner``) calls :func:`chunk` instead, one chunk at a time, for
its checkpoints, history and early stopping; both scan the same :func:`train_step`.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, NamedTuple

import chex
import jax
import jax.numpy as jnp
from jax import lax

from ipblr_jax import agents, replay
from ipblr_jax.agents import Batch, Step
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.train_env import Env

PyTree = Any


class TrainState(NamedTuple):
    """One point's whole training state (a vmapped axis is added in front)."""

    agent: Any  # the agent's own state: its params, target params and the rest
    opt_state: PyTree  # the agent's optimiser state
    buffer: PyTree  # ring buffer of the agent's rows, [buffer_size, ...]
    env_state: PyTree
    obs: jax.Array  # [obs_dim], or [] int32 on one-hot envs (train_env.Env.encode)
    episode_return: jax.Array  # [] running return of the current episode
    episode_length: jax.Array  # [] int32
    step: jax.Array  # [] int32, env steps taken
    key: jax.Array  # typed PRNG key


class StepMetrics(NamedTuple):
    """Per env step: the episode that ended there, if any, and the TD loss.

    On stochastic DeepSea the episode's bsuite flags too (``train_env.Env.
    episode_flags``); elsewhere they are None (no leaf).
    """

    done: jax.Array  # [] bool
    episode_return: jax.Array  # [] return of the episode ending here (else 0)
    episode_length: jax.Array  # [] int32
    loss: jax.Array  # []
    episode_bad: jax.Array | None = None  # [] bool: a "left" on the diagonal
    episode_treasure: jax.Array | None = None  # [] bool: the treasure, noise-free


class BlockMetrics(NamedTuple):
    head: Any  # the agent's refit that opens the block: its ``refit_metrics``
    loss: jax.Array  # [] mean TD loss over the block's steps
    steps: StepMetrics  # [block_steps] per step


@dataclasses.dataclass(frozen=True)
class Setup:
    """What one static config fixes at trace time: the config, the env, the agent,
    and the env steps of a block (the agent's ``block_steps``, or fewer for a budget
    shorter than one block: :func:`block_steps_for`)."""

    static: StaticConfig
    env: Env
    agent: agents.Agent
    block_steps: int

    @classmethod
    def make(cls, static: StaticConfig, block_steps: int | None = None) -> Setup:
        env = Env.make(static.env)
        agent = agents.make_agent(static, env.num_actions)
        return cls(static, env, agent, block_steps or static.block_steps)


def init_state(setup: Setup, hp: HParams, key: jax.Array) -> TrainState:
    """A fresh state for one point; ``key`` is that point's seed key.

    The keys in order: the networks' and the env's, then the agent's own draws
    (:meth:`ipblr_jax.agents.Agent.init_draw`), then DeepSea's action mapping.
    """
    key, key_net, key_env = jax.random.split(key, 3)
    env, agent, size = setup.env, setup.agent, setup.static.buffer_size
    agent_state = agent.init(key_net, env.obs_dim, hp)
    agent_state, key = agent.init_draw(agent_state, key)
    key_mapping = None  # mapping=seed only: this run's DeepSea action mapping
    if env.mapping == "seed":
        key, key_mapping = jax.random.split(key)
    obs, env_state = env.start(key_env, key_mapping)
    held = (size, *env.obs_shape)  # one-hot envs: an int32 index per row
    transitions = Batch(
        obs=jnp.zeros(held, env.obs_dtype),
        action=jnp.zeros((size,), jnp.int32),
        reward=jnp.zeros((size,)),
        next_obs=jnp.zeros(held, env.obs_dtype),
        terminated=jnp.zeros((size,), bool),
    )
    return TrainState(
        agent=agent_state,
        opt_state=agent.init_optimizer(agent_state, hp),
        buffer=agent.init_buffer(transitions),
        env_state=env_state,
        obs=env.encode(obs),
        episode_return=jnp.zeros(()),
        episode_length=jnp.zeros((), jnp.int32),
        step=jnp.zeros((), jnp.int32),
        key=key,
    )


def train_step(
    setup: Setup, hp: HParams, state: TrainState, learn: bool
) -> tuple[TrainState, StepMetrics]:
    """One env step for one point (Algorithm 1 lines 6-13 and 18 for ipblr).

    The agent's action, one env step, the write of the agent's buffer row, then the
    agent's update from the step (its Adam steps when ``learn``, its target copies,
    its per-step posterior updates and held draws: ``Agent.update``). The loop's key
    splits in five each step: the one it carries on, the action's, the env's, the
    minibatch's and the loss's; the row and the update take theirs from the first.
    """
    static, env, agent = setup.static, setup.env, setup.agent
    key, key_act, key_env, key_batch, key_loss = jax.random.split(state.key, 5)
    action = agent.act(state.agent, hp, state.step, key_act, state.obs)
    obs, env_state, reward, terminated, truncated, info = env.step(
        key_env, state.env_state, action
    )
    # On truncation gymnax has already reset: bootstrap from the final observation.
    next_obs = env.encode(info["final_observation"])
    transition = Batch(
        state.obs,
        action,
        jnp.asarray(reward, jnp.float32),
        next_obs,
        jnp.asarray(terminated, bool),
    )
    key, row = agent.row(state.agent, key, transition)
    buffer = replay.write(state.buffer, state.step % static.buffer_size, row)
    done = jnp.logical_or(terminated, truncated)
    step = state.step + 1
    agent_state, opt_state, key, loss = agent.update(
        state.agent,
        state.opt_state,
        hp,
        key,
        Step(
            transition=transition,
            done=done,
            step=step,
            buffer=buffer,
            filled=jnp.minimum(step, static.buffer_size),
            key_act=key_act,
            key_batch=key_batch,
            key_loss=key_loss,
        ),
        learn,
    )
    episode_return = state.episode_return + reward
    episode_length = state.episode_length + 1
    flags = env.episode_flags(state.env_state, env_state)  # stochastic DeepSea
    metrics = StepMetrics(
        done=done,
        episode_return=jnp.where(done, episode_return, 0.0),
        episode_length=jnp.where(done, episode_length, 0),
        loss=loss,
        episode_bad=None if flags is None else done & flags[0],
        episode_treasure=None if flags is None else done & flags[1],
    )
    state = TrainState(
        agent=agent_state,
        opt_state=opt_state,
        buffer=buffer,
        env_state=env_state,
        obs=env.encode(obs),
        episode_return=jnp.where(done, 0.0, episode_return),
        episode_length=jnp.where(done, 0, episode_length),
        step=step,
        key=key,
    )
    return state, metrics


def refit_step(setup: Setup, hp: HParams, state: TrainState):
    """The agent's update that opens a block, ``Agent.refit``: ``(state, metrics)``
    (a no-op for the agents that never refit, whose metrics have no fields)."""
    filled = jnp.minimum(state.step, setup.static.buffer_size)
    agent_state, opt_state, metrics, key = setup.agent.refit(
        state.agent, state.opt_state, hp, state.buffer, filled, state.key
    )
    return state._replace(agent=agent_state, opt_state=opt_state, key=key), metrics


def warmup(setup: Setup, hp: HParams, state: TrainState):
    """``static.warmup`` steps that fill the buffer, without learning."""

    def body(state, _):
        return train_step(setup, hp, state, learn=False)

    return lax.scan(body, state, length=setup.static.warmup)


def chunk(setup: Setup, chunk_blocks: int, hp: HParams, state: TrainState):
    """``chunk_blocks`` blocks: each a refit, then ``setup.block_steps`` learning
    steps."""

    def steps(state, _):
        return train_step(setup, hp, state, learn=True)

    def block(state, _):
        state, head = refit_step(setup, hp, state)
        state, step_metrics = lax.scan(steps, state, length=setup.block_steps)
        return state, BlockMetrics(head, jnp.mean(step_metrics.loss), step_metrics)

    return lax.scan(block, state, length=chunk_blocks)


def evaluate(setup: Setup, agent_state, run_env_state, key: jax.Array):
    """Greedy returns ``[eval_episodes]``: posterior mean / noise-free net / epsilon 0,
    on the env of ``run_env_state`` (the point's training env state: its DeepSea
    action mapping)."""
    env, agent = setup.env, setup.agent
    keys = jax.random.split(key, setup.static.eval_episodes)

    def episode(key):
        key, key_reset = jax.random.split(key)
        obs, env_state = env.reset(key_reset, run_env_state)

        def body(carry, _):
            key, obs, env_state, total, running = carry
            key, key_step = jax.random.split(key)
            # The greedy action's own key, apart from the env's stream.
            key_greedy = jax.random.fold_in(key_step, 1)
            action = agent.greedy_action(agent_state, key_greedy, env.encode(obs))
            obs, env_state, reward, terminated, truncated, _ = env.step(
                key_step, env_state, action
            )
            total = total + jnp.where(running, reward, 0.0)
            running = running & ~(terminated | truncated)
            return (key, obs, env_state, total, running), None

        init = (key, obs, env_state, jnp.zeros(()), jnp.ones((), bool))
        carry, _ = lax.scan(body, init, length=setup.static.max_steps_in_episode)
        return carry[3]

    return jax.vmap(episode)(keys)


def state_bytes_per_point(static: StaticConfig, hp: HParams) -> dict[str, int]:
    """Bytes of one point's training state, by part (traced only, nothing compiles).

    Keys: ``buffer``, ``params`` (online and target), ``agent`` (the rest of the
    agent's state: a BLR head's posterior, bootdqn's priors), ``optimizer``, ``other``
    (env state, keys, counters) and ``total``.
    """
    setup = Setup.make(static)
    shapes = jax.eval_shape(
        functools.partial(init_state, setup), hp.as_arrays(), jax.random.key(0)
    )

    def size(tree) -> int:
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))

    nets = [getattr(shapes.agent, name, ()) for name in ("params", "target_params")]
    params = size(nets)
    parts = {
        "buffer": size(shapes.buffer),
        "params": params,
        "agent": size(shapes.agent) - params,
        "optimizer": size(shapes.opt_state),
    }
    parts["other"] = size(shapes) - sum(parts.values())
    parts["total"] = size(shapes)
    return parts


class TrainOutput(NamedTuple):
    """What :func:`make_train`'s ``train`` returns for one point.

    Attributes:
        state: the final :class:`TrainState` (``state.agent`` is the trained agent).
        warmup: the warm-up's :class:`StepMetrics`, ``[warmup]`` each.
        blocks: every block's :class:`BlockMetrics`, ``[num_blocks, ...]``; the
            episodes that ended at each step are in ``blocks.steps``.
    """

    state: TrainState
    warmup: StepMetrics
    blocks: BlockMetrics


def block_steps_for(static: StaticConfig, num_steps: int) -> int:
    """The env steps of a block for a budget of ``num_steps`` env steps (warm-up
    included): the agent's own ``static.block_steps``, or, for a budget that ends
    before one whole block past the warm-up, the rest of the budget (one short
    block)."""
    rest = num_steps - static.warmup
    return rest if 0 < rest < static.block_steps else static.block_steps


def num_blocks(static: StaticConfig, num_steps: int) -> int:
    """The blocks that a budget of ``num_steps`` env steps (warm-up included) takes,
    rounded up to whole blocks of :func:`block_steps_for`; none for the warm-up
    alone."""
    rest = num_steps - static.warmup
    if rest <= 0:
        return 0
    return math.ceil(rest / block_steps_for(static, num_steps))


def make_train(config: StaticConfig, num_steps: int):
    """The whole training program for one point, on PureJaxRL's shape.

    Returns ``train(key, hparams) -> TrainOutput``: ``key`` a typed PRNG key ``[]``
    (the point's seed), ``hparams`` an :class:`HParams` of scalars. It is pure, so
    ``jax.jit(jax.vmap(train))`` runs many seeds (and hyperparameter points, with
    ``in_axes``) in one compiled call. It runs the warm-up and then
    :func:`num_blocks` blocks, ``warmup + blocks * block_steps`` env steps in all
    (``num_steps`` rounded up to whole blocks of :func:`block_steps_for`: any budget
    of at least the warm-up), with :func:`chunk`'s step function.
    """
    if isinstance(num_steps, bool) or not isinstance(num_steps, int):
        raise ValueError(f"num_steps must be an integer, got {num_steps!r}")
    if num_steps < config.warmup:
        raise ValueError(
            f"num_steps must be at least the warm-up ({config.warmup}), got {num_steps}"
        )
    setup = Setup.make(config, block_steps_for(config, num_steps))
    blocks = num_blocks(config, num_steps)

    def train(key: jax.Array, hparams: HParams) -> TrainOutput:
        chex.assert_shape(key, ())
        chex.assert_rank(jax.tree.leaves(hparams), 0)  # one point: scalars
        state = init_state(setup, hparams, key)
        state, warmup_metrics = warmup(setup, hparams, state)
        state, block_metrics = chunk(setup, blocks, hparams, state)
        return TrainOutput(state, warmup_metrics, block_metrics)

    return train


def episode_returns(output: TrainOutput) -> tuple[jax.Array, jax.Array]:
    """``(returns, done)``, each ``[..., steps]``: every step's finished episode's
    return and whether one finished there, the warm-up's steps first."""
    blocks = output.blocks.steps
    lead = blocks.done.shape[:-2]
    done = jnp.concatenate(
        [output.warmup.done, jnp.reshape(blocks.done, (*lead, -1))], -1
    )
    returns = jnp.concatenate(
        [
            output.warmup.episode_return,
            jnp.reshape(blocks.episode_return, (*lead, -1)),
        ],
        -1,
    )
    return returns, done
