"""The training program: Algorithm 1 as one jitted ``lax.scan``, vmapped over points.

A *point* is one (hyperparameter point, seed) pair; ``P = H * S`` points run in one
compiled call, sharded along the point axis over every device (of every process,
under ``jax.distributed``: :mod:`ipblr_jax.harness.distributed`).

Loop shape (DESIGN.md section 2):

* ``warmup``: ``static.warmup`` env steps that act with the initial policy and fill the
  replay buffer, with no learning;
* a *block*: one BLR head update (Algorithm 2, between two scans, never under a
  ``lax.cond``) followed by ``static.blr_every`` env steps, each with one Thompson draw,
  one env step, one buffer write and one Adam step on a minibatch;
* a *chunk*: ``lax.scan`` over ``chunk_blocks`` blocks; the host loops over chunks.

So the first BLR update runs right after the warm-up, and then every ``blr_every`` steps.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import lax
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ipblr_jax import agents
from ipblr_jax.agents import Batch, HeadMetrics
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.train_env import Env

PyTree = Any


class TrainState(NamedTuple):
    """One point's whole training state (a vmapped axis is added in front)."""

    agent: agents.AgentState  # params, target params, posterior, beta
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
    """Per env step: the episode that ended there, if any, and the TD loss."""

    done: jax.Array  # [] bool
    episode_return: jax.Array  # [] return of the episode ending here (else 0)
    episode_length: jax.Array  # [] int32
    loss: jax.Array  # []


class BlockMetrics(NamedTuple):
    head: HeadMetrics  # the BLR update that opens the block
    loss: jax.Array  # [] mean TD loss over the block's steps
    steps: StepMetrics  # [blr_every] per step


@dataclasses.dataclass(frozen=True)
class Setup:
    """What one static config fixes at trace time: the config, the env, the agent."""

    static: StaticConfig
    env: Env
    agent: agents.Agent

    @classmethod
    def make(cls, static: StaticConfig) -> Setup:
        env = Env.make(static)
        return cls(static, env, agents.make_agent(static, env.num_actions))


def init_state(setup: Setup, hp: HParams, key: jax.Array) -> TrainState:
    """A fresh state for one point; ``key`` is that point's seed key."""
    key, key_net, key_env = jax.random.split(key, 3)
    key_draw = None  # draw=step: no held noise (and the same keys as before it existed)
    if setup.static.draw == "episode":
        key, key_draw = jax.random.split(key)
    env, size = setup.env, setup.static.buffer_size
    key_mapping = None  # mapping=seed only: this run's DeepSea action mapping
    if env.mapping == "seed":
        key, key_mapping = jax.random.split(key)
    rows = (size, setup.static.ensemble_size)  # bootdqn's bootstrap mask, if any
    agent_state = setup.agent.init(key_net, env.obs_dim, hp)
    obs, env_state = env.start(key_env, key_mapping)
    held = (size, *env.obs_shape)  # one-hot envs: an int32 index per row
    # bootdqn with prior_cache: its priors' values, [K, A] a row
    priors = jnp.zeros((*rows, env.num_actions)) if setup.static.prior_cache else None
    buffer = Batch(
        obs=jnp.zeros(held, env.obs_dtype),
        action=jnp.zeros((size,), jnp.int32),
        reward=jnp.zeros((size,)),
        next_obs=jnp.zeros(held, env.obs_dtype),
        terminated=jnp.zeros((size,), bool),
        mask=jnp.zeros(rows, bool) if setup.static.bootstrap_masked else None,
        prior_q=priors,
        next_prior_q=priors,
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


def _write(buffer: Batch, index, transition: Batch) -> Batch:
    return jax.tree.map(lambda b, x: b.at[index].set(x), buffer, transition)


def _sample_minibatch(buffer: Batch, filled, key, size: int) -> Batch:
    # randint, never a permutation: the minibatch is the hot path (DESIGN.md section 4).
    index = jax.random.randint(key, (size,), 0, filled)
    return jax.tree.map(lambda b: b[index], buffer)


def _sample_training_set(
    buffer: Batch, filled, key, size: int
) -> tuple[Batch, jax.Array]:
    """``size`` distinct transitions, uniform over the filled part of the buffer, and
    ``valid [size]``: False on the rows drawn from the unfilled part, which only
    happens while ``filled < size`` (the training set is then the whole filled part)."""
    capacity = buffer.reward.shape[0]
    noise = jax.random.uniform(key, (capacity,))
    noise = jnp.where(jnp.arange(capacity) < filled, noise, 2.0)
    _, index = lax.top_k(-noise, size)
    return jax.tree.map(lambda b: b[index], buffer), index < filled


def train_step(
    setup: Setup, hp: HParams, state: TrainState, learn: bool
) -> tuple[TrainState, StepMetrics]:
    """One step of Algorithm 1 (lines 6-13 and 18) for one point.

    One action (a Thompson draw for the BLR agents), one env step, one ring-buffer
    write and, when ``learn``, one Adam step on a minibatch; the target network is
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
    key, mask = agents.bootstrap_mask(static, key)  # bootdqn's, if mask_prob < 1
    # On truncation gymnax has already reset: bootstrap from the final observation.
    next_obs = env.encode(info["final_observation"])
    prior_q = next_prior_q = None
    if static.prior_cache:  # bootdqn: its frozen priors' values, stored with the row
        rows = jnp.stack([state.obs, next_obs])
        prior_q, next_prior_q = agent.prior_q_values(state.agent.prior_params, rows)
    transition = Batch(
        state.obs,
        action,
        jnp.asarray(reward, jnp.float32),
        next_obs,
        jnp.asarray(terminated, bool),
        mask,
        prior_q,
        next_prior_q,
    )
    buffer = _write(state.buffer, state.step % static.buffer_size, transition)
    step = state.step + 1
    params, opt_state, loss = state.agent.params, state.opt_state, jnp.zeros(())
    if learn:
        filled = jnp.minimum(step, static.buffer_size)
        batch = _sample_minibatch(buffer, filled, key_batch, static.batch_size)
        loss, grads = jax.value_and_grad(agent.td_loss)(
            params, state.agent, hp, batch, key_loss
        )
        updates, opt_state = agents.optimizer().update(grads, opt_state, params)
        params = optax.apply_updates(params, updates)
    done = jnp.logical_or(terminated, truncated)
    # Algorithm 1 line 18, per point: theta^- <- theta at every episode end (or on
    # the static target_period schedule).
    if static.target_period is None:
        copy = done
    else:
        copy = step % static.target_period == 0
    target_params = jax.tree.map(
        lambda new, old: jnp.where(copy, new, old), params, state.agent.target_params
    )
    episode_return = state.episode_return + reward
    episode_length = state.episode_length + 1
    metrics = StepMetrics(
        done=done,
        episode_return=jnp.where(done, episode_return, 0.0),
        episode_length=jnp.where(done, episode_length, 0),
        loss=loss,
    )
    state = state._replace(
        agent=state.agent._replace(params=params, target_params=target_params),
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


def blr_step(
    setup: Setup, hp: HParams, state: TrainState
) -> tuple[TrainState, HeadMetrics]:
    """The BLR head update of one point (a no-op for noisynet and dqn)."""
    static = setup.static
    if not static.is_blr:  # no head to refit, no training set to sample
        return state, setup.agent.head_update(state.agent, hp, None)[1]
    key, key_sample = jax.random.split(state.key)
    key_draw = None
    if static.targets != "mean":  # targets=mean keeps its key stream bit for bit
        key_sample, key_draw = jax.random.split(key_sample)
    filled = jnp.minimum(state.step, static.buffer_size)
    batch, valid = _sample_training_set(
        state.buffer, filled, key_sample, static.blr_size
    )
    agent_state, metrics = setup.agent.head_update(
        state.agent, hp, batch, valid, key_draw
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
    """``chunk_blocks`` blocks: each a BLR update, then ``blr_every`` learning steps."""

    def steps(state, _):
        return train_step(setup, hp, state, learn=True)

    def block(state, _):
        state, head = blr_step(setup, hp, state)
        state, step_metrics = lax.scan(steps, state, length=setup.static.blr_every)
        return state, BlockMetrics(head, jnp.mean(step_metrics.loss), step_metrics)

    return lax.scan(block, state, length=chunk_blocks)


def evaluate(
    setup: Setup, agent_state: agents.AgentState, run_env_state, key: jax.Array
):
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


class Program(NamedTuple):
    """The jitted, vmapped functions of one static config (all over the point axis)."""

    init: Any
    warmup: Any
    chunk: Any
    evaluate: Any
    setup: Setup


def _point_mesh() -> Mesh:
    # All devices of all processes (jax.distributed), ordered by process: each
    # process holds one contiguous block of points. With one process: its devices.
    return Mesh(np.asarray(jax.devices()), ("points",))


def _per_device(fn, num_args: int):
    """``shard_map(vmap(fn))``: each device runs its own block of points.

    The points never talk to each other, so ``shard_map`` states what automatic
    partitioning might miss: no collective, no resharding of the buffer, ever.
    """
    specs = (PartitionSpec("points"),) * num_args
    return jax.shard_map(
        jax.vmap(fn),
        mesh=_point_mesh(),
        in_specs=specs,
        out_specs=PartitionSpec("points"),
        check_vma=False,  # no collectives: nothing to check
    )


def build_program(static: StaticConfig, chunk_blocks: int) -> Program:
    """The program of one static config: every function maps over the point axis,
    sharded over every device (of every process). Nothing compiles here; ``Run`` compiles each
    function once per shape and keeps it in its cache."""
    setup = Setup.make(static)
    bind = functools.partial
    return Program(
        init=jax.jit(_per_device(bind(init_state, setup), 2)),
        warmup=jax.jit(_per_device(bind(warmup, setup), 2), donate_argnums=1),
        chunk=jax.jit(
            _per_device(bind(chunk, setup, chunk_blocks), 2), donate_argnums=1
        ),
        evaluate=jax.jit(_per_device(bind(evaluate, setup), 3)),
        setup=setup,
    )


def point_sharding(num_points: int) -> tuple[NamedSharding, int]:
    """The sharding of the point axis over all devices, and the padded size."""
    mesh = _point_mesh()
    padded = -(-num_points // mesh.size) * mesh.size
    return NamedSharding(mesh, PartitionSpec("points")), padded


def state_bytes_per_point(static: StaticConfig) -> dict[str, int]:
    """Bytes of one point's training state, by part (traced only, nothing compiles).

    Keys: ``buffer``, ``params`` (online, target, bootdqn's priors), ``optimizer``,
    ``posterior``, ``other`` (env state, keys, counters) and ``total``.
    """
    setup = Setup.make(static)
    shapes = jax.eval_shape(
        functools.partial(init_state, setup), HParams().as_arrays(), jax.random.key(0)
    )

    def size(tree) -> int:
        return sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(tree))

    parts = {
        "buffer": size(shapes.buffer),
        "params": size(
            (shapes.agent.params, shapes.agent.target_params, shapes.agent.prior_params)
        ),
        "optimizer": size(shapes.opt_state),
        "posterior": size((shapes.agent.posterior, shapes.agent.beta)),
    }
    parts["other"] = size(shapes) - sum(parts.values())
    parts["total"] = size(shapes)
    return parts
