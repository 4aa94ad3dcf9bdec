"""The training program: Algorithm 1 as one jitted ``lax.scan``, vmapped over points.

A *point* is one (hyperparameter point, seed) pair; ``P = H * S`` points run in one
compiled call, sharded along the point axis over the devices.

Loop shape:

* ``warmup``: ``static.warmup`` env steps that act with the initial policy and fill the
  replay buffer, with no learning;
* a *block*: the agent's refit (for a BLR head Algorithm 2, between two scans, never
  under a ``lax.cond``; a no-op for the others) followed by ``static.block_steps`` env
  steps, each with one action (a Thompson draw for the BLR agents), one env step, one
  buffer write and one Adam step on a minibatch;
* a *chunk*: ``lax.scan`` over ``chunk_blocks`` blocks.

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
import optax
from jax import lax

from ipblr_jax import agents, replay
from ipblr_jax.agents import Batch, HeadMetrics
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.train_env import Env

PyTree = Any


class TrainState(NamedTuple):
    """One point's whole training state (a vmapped axis is added in front)."""

    agent: Any  # the agent's own state: its params, target params and the rest
    opt_state: PyTree
    buffer: Batch  # ring buffer, [buffer_size, ...]
    env_state: PyTree
    obs: jax.Array  # [obs_dim], or [] int32 on one-hot envs (train_env.Env.encode)
    episode_return: jax.Array  # [] running return of the current episode
    episode_length: jax.Array  # [] int32
    step: jax.Array  # [] int32, env steps taken
    key: jax.Array  # typed PRNG key
    blr_failures: jax.Array  # [] int32, rejected non-finite BLR updates
    # ``draw=episode``: the key of this episode's held exploration noise (typed PRNG
    # key); None (no leaf, so the checkpoint layout is unchanged) under ``draw=step``.
    episode_key: jax.Array | None = None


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
    head: HeadMetrics  # the BLR update that opens the block
    loss: jax.Array  # [] mean TD loss over the block's steps
    steps: StepMetrics  # [block_steps] per step


@dataclasses.dataclass(frozen=True)
class Setup:
    """What one static config fixes at trace time: the config, the env, the agent."""

    static: StaticConfig
    env: Env
    agent: agents.Agent

    @classmethod
    def make(cls, static: StaticConfig) -> Setup:
        env = Env.make(static.env)
        return cls(static, env, agents.make_agent(static, env.num_actions))


def init_state(setup: Setup, hp: HParams, key: jax.Array) -> TrainState:
    """A fresh state for one point; ``key`` is that point's seed key."""
    key, key_net, key_env = jax.random.split(key, 3)
    key_draw = None  # noise drawn at every step: no held key
    if setup.static.options.held_draw:
        key, key_draw = jax.random.split(key)
    env, size = setup.env, setup.static.buffer_size
    key_mapping = None  # mapping=seed only: this run's DeepSea action mapping
    if env.mapping == "seed":
        key, key_mapping = jax.random.split(key)
    agent_state = setup.agent.init(key_net, env.obs_dim, hp)
    obs, env_state = env.start(key_env, key_mapping)
    held = (size, *env.obs_shape)  # one-hot envs: an int32 index per row
    buffer = Batch(
        obs=jnp.zeros(held, env.obs_dtype),
        action=jnp.zeros((size,), jnp.int32),
        reward=jnp.zeros((size,)),
        next_obs=jnp.zeros(held, env.obs_dtype),
        terminated=jnp.zeros((size,), bool),
        **setup.agent.buffer_extras(size),
    )
    return TrainState(
        agent=agent_state,
        opt_state=setup.agent.init_optimizer(agent_state.params, hp),
        buffer=buffer,
        env_state=env_state,
        obs=env.encode(obs),
        episode_return=jnp.zeros(()),
        episode_length=jnp.zeros((), jnp.int32),
        step=jnp.zeros((), jnp.int32),
        key=key,
        blr_failures=jnp.zeros((), jnp.int32),
        episode_key=key_draw,
    )


def train_step(
    setup: Setup, hp: HParams, state: TrainState, learn: bool
) -> tuple[TrainState, StepMetrics]:
    """One step of Algorithm 1 (lines 6-13 and 18) for one point.

    One action (a Thompson draw for the BLR agents), one env step, one ring-buffer
    write and, when ``learn``, one Adam step on a minibatch (the agent's
    ``updates_per_step``, each on its own minibatch); the target network is
    copied at every episode end (Algorithm 1 line 18), or every
    ``static.target_period`` steps where that is set.
    """
    static, env, agent = setup.static, setup.env, setup.agent
    key, key_act, key_env, key_batch, key_loss = jax.random.split(state.key, 5)
    held = state.episode_key is not None  # draw=episode: this episode's noise
    action = agent.act(
        state.agent, hp, state.step, state.episode_key if held else key_act, state.obs
    )
    obs, env_state, reward, terminated, truncated, info = env.step(
        key_env, state.env_state, action
    )
    # On truncation gymnax has already reset: bootstrap from the final observation.
    next_obs = env.encode(info["final_observation"])
    # The agent's own fields of the row (bootdqn: its mask and its priors' values).
    key, extras = agent.row_extras(state.agent, key, state.obs, next_obs)
    transition = Batch(
        state.obs,
        action,
        jnp.asarray(reward, jnp.float32),
        next_obs,
        jnp.asarray(terminated, bool),
        **extras,
    )
    buffer = replay.write(state.buffer, state.step % static.buffer_size, transition)
    done = jnp.logical_or(terminated, truncated)
    # The agent's own per-step update (su: its regression and its held draw).
    agent_state, key = agent.observe(state.agent, hp, key, transition, done)
    step = state.step + 1
    params, opt_state, loss = agent_state.params, state.opt_state, jnp.zeros(())
    if learn:
        filled = jnp.minimum(step, static.buffer_size)

        def update(carry, keys):
            params, opt_state = carry
            batch = replay.sample_minibatch(buffer, filled, keys[0], static.batch_size)
            loss, grads = jax.value_and_grad(agent.td_loss)(
                params, agent_state, hp, batch, keys[1]
            )
            updates, opt_state = agents.optimizer().update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        count = static.options.updates_per_step
        if count == 1:
            keys = (key_batch, key_loss)
            (params, opt_state), loss = update((params, opt_state), keys)
        else:  # several Adam steps, each on its own minibatch and its own loss key
            keys = (
                jax.random.split(key_batch, count),
                jax.random.split(key_loss, count),
            )
            (params, opt_state), losses = lax.scan(update, (params, opt_state), keys)
            loss = jnp.mean(losses)
    # Algorithm 1 line 18, per point: theta^- <- theta at every episode end (or on
    # the static target_period schedule).
    if static.target_period is None:
        copy = done
    else:
        copy = step % static.target_period == 0
    target_params = jax.tree.map(
        lambda new, old: jnp.where(copy, new, old), params, agent_state.target_params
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
    state = state._replace(
        agent=agent_state._replace(params=params, target_params=target_params),
        opt_state=opt_state,
        buffer=buffer,
        env_state=env_state,
        obs=env.encode(obs),
        episode_return=jnp.where(done, 0.0, episode_return),
        episode_length=jnp.where(done, 0, episode_length),
        step=step,
        key=key,
        # draw=episode: the next episode draws afresh, from the key this step left
        # unused.
        episode_key=_select_key(done, key_act, state.episode_key) if held else None,
    )
    return state, metrics


def _select_key(pred, on_true: jax.Array, on_false: jax.Array) -> jax.Array:
    """``jnp.where`` for typed PRNG keys (through their raw data)."""
    data = jnp.where(pred, jax.random.key_data(on_true), jax.random.key_data(on_false))
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(on_true))


def refit_step(
    setup: Setup, hp: HParams, state: TrainState
) -> tuple[TrainState, HeadMetrics]:
    """The agent's refit that opens a block (a no-op for noisynet, dqn, bootdqn)."""
    filled = jnp.minimum(state.step, setup.static.buffer_size)
    agent_state, metrics, key = setup.agent.refit(
        state.agent, hp, state.buffer, filled, state.key
    )
    state = state._replace(
        agent=agent_state,
        key=key,
        blr_failures=state.blr_failures + metrics.failed,
    )
    return state, metrics


def warmup(setup: Setup, hp: HParams, state: TrainState):
    """``static.warmup`` steps that fill the buffer, without learning."""

    def body(state, _):
        return train_step(setup, hp, state, learn=False)

    return lax.scan(body, state, length=setup.static.warmup)


def chunk(setup: Setup, chunk_blocks: int, hp: HParams, state: TrainState):
    """``chunk_blocks`` blocks: each a refit, then ``block_steps`` learning steps."""

    def steps(state, _):
        return train_step(setup, hp, state, learn=True)

    def block(state, _):
        state, head = refit_step(setup, hp, state)
        state, step_metrics = lax.scan(steps, state, length=setup.static.block_steps)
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
            q = agent.greedy_q(agent_state, env.encode(obs))
            action = jnp.argmax(q).astype(jnp.int32)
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

    params = size((shapes.agent.params, shapes.agent.target_params))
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


def num_blocks(static: StaticConfig, num_steps: int) -> int:
    """The blocks that a budget of ``num_steps`` env steps (warm-up included) takes,
    rounded up to whole blocks, at least one."""
    return max(1, math.ceil((num_steps - static.warmup) / static.block_steps))


def make_train(config: StaticConfig, num_steps: int):
    """The whole training program for one point, on PureJaxRL's shape.

    Returns ``train(key, hparams) -> TrainOutput``: ``key`` a typed PRNG key ``[]``
    (the point's seed), ``hparams`` an :class:`HParams` of scalars. It is pure, so
    ``jax.jit(jax.vmap(train))`` runs many seeds (and hyperparameter points, with
    ``in_axes``) in one compiled call. It runs the warm-up and then
    :func:`num_blocks` blocks, ``warmup + blocks * block_steps`` env steps in all
    (``num_steps`` rounded up to whole blocks), with :func:`chunk`'s step function.
    """
    if isinstance(num_steps, bool) or not isinstance(num_steps, int):
        raise ValueError(f"num_steps must be an integer, got {num_steps!r}")
    if num_steps <= config.warmup:
        raise ValueError(
            f"num_steps must exceed the warm-up ({config.warmup}), got {num_steps}"
        )
    setup = Setup.make(config)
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
