"""What every agent shares: the transition, Adam, the option groups' base, an agent
family's record, and the base class :class:`Agent`, which is the protocol that the
training loop calls (and the default schedule: one Adam step a step, a target copy at
each episode's end).

An agent family is one module (``ipblr_jax.agents.<family>``) with its network, its
state, its loss, its update and its option groups, and one entry in
:data:`ipblr_jax.agents.FAMILIES`. The loop (:mod:`ipblr_jax.train`) steps the env,
writes the agent's buffer row and calls the agent's :meth:`Agent.update`; it reads no
field of any agent's state, rows or metrics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, ClassVar, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import linen as nn

from ipblr_jax import replay
from ipblr_jax.options import build_group
from ipblr_jax.targets import td_targets

PyTree = Any
BLOCK_STEPS = 2000  # env steps of a block for an agent that never refits
DRAWS = ("step", "episode")


class Batch(NamedTuple):
    """Transitions ``(s_t, a_t, r_t, s_{t+1}, terminated)``; ``[N, ...]`` fields (one
    row: no leading axis). An agent's buffer rows are these, or its own NamedTuple
    that begins with these five fields (bootdqn's adds its mask and prior values)."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


class Step(NamedTuple):
    """What the loop hands :meth:`Agent.update` after each env step.

    Attributes:
        transition: the step's :class:`Batch` row (no leading axis).
        done: ``[]`` bool, whether the episode ended there (terminated or truncated).
        step: ``[]`` int32, the env steps taken, this one included.
        buffer: the replay buffer of the agent's rows, ``[buffer_size, ...]``, this
            step's row written.
        filled: ``[]`` int32, the buffer's rows written so far.
        key_act: the key the step's action was drawn with (a held draw's next key).
        key_batch: the step's minibatch key.
        key_loss: the step's loss key.
    """

    transition: Batch
    done: jax.Array
    step: jax.Array
    buffer: PyTree
    filled: jax.Array
    key_act: jax.Array
    key_batch: jax.Array
    key_loss: jax.Array


class NoMetrics(NamedTuple):
    """The refit metrics of an agent that never refits: none."""


class QState(NamedTuple):
    """An agent that is its network alone (dqn, noisynet).

    Attributes:
        params: the online network's flax params.
        target_params: the target network's, ``theta^-``.
        draw_key: ``draw=episode``: the key of this episode's held noise (a typed PRNG
            key); None (no leaf) otherwise.
    """

    params: PyTree
    target_params: PyTree
    draw_key: jax.Array | None = None


class NoHParams(NamedTuple):
    """The traced options of an agent that has none of its own."""

    def validate(self) -> None:
        """Nothing to check."""


@dataclasses.dataclass(frozen=True)
class AgentOptions:
    """The static options of an agent family: a frozen dataclass of its own.

    :meth:`block_steps_in` is how many env steps a block of the loop has (one refit,
    then that many steps: the loop's one static schedule), ``block_steps`` by default;
    ``held_draw`` whether the agent's exploration noise is held for an episode (one
    key per episode, kept in its state, instead of one per step).
    """

    @property
    def block_steps(self) -> int:
        return BLOCK_STEPS

    def block_steps_in(self, static) -> int:
        """The env steps of a block under the shared config ``static`` (an agent whose
        block is lined up with episodes reads their length there)."""
        del static
        return self.block_steps

    @property
    def held_draw(self) -> bool:
        return False

    def check_warmup(self, static) -> None:
        """``ValueError`` unless ``static.warmup`` (an int) is enough for the agent's
        first update: here a whole minibatch, ``static.batch_size`` rows (an agent
        that samples with replacement from fewer rows may ask for less)."""
        if static.warmup < static.batch_size:
            raise ValueError(
                f"warmup must be an integer >= {static.batch_size} (the batch size), "
                f"got {static.warmup!r}"
            )

    def check(self, static) -> None:
        """``ValueError`` where the options do not fit the shared config ``static``."""
        del static


@dataclasses.dataclass(frozen=True)
class Family:
    """An agent family's record: its option groups and how to make the agent.

    Attributes:
        Options: its static options' class (a frozen dataclass).
        HParams: its traced options' class (a NamedTuple of scalars).
        make: ``make(static, num_actions, one_hot_width) -> Agent``.
        defaults: this agent's defaults of ``Options`` fields, where they differ from
            the class's own (ipblr and bdqn share a class).
        doc: one line on what the agent is.
        presets: the values that the command line gives this agent where the user
            gives none, by env id (``None``: on every env; an env's own go over
            those), each a key of the shared config or of this family's groups,
            static or traced. The library's constructors (``make_config``,
            ``default_hparams``) do not read them.
        preset_source: where the presets come from, in a few words (``--help``).
    """

    Options: type
    HParams: type
    make: Callable[..., Agent]
    defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    doc: str = ""
    presets: dict[str | None, dict[str, Any]] = dataclasses.field(default_factory=dict)
    preset_source: str = ""

    def options(self, **values) -> Any:
        """The static options: this agent's defaults, then ``values``."""

        return build_group(self.Options, "this agent", {**self.defaults, **values})

    def preset(self, env_id: str) -> dict[str, Any]:
        """The presets on ``env_id``: those of every env, then the env's own."""
        return {**self.presets.get(None, {}), **self.presets.get(env_id, {})}


def optimizer(learning_rate: jax.Array | float = 0.0) -> optax.GradientTransformation:
    """Adam with its learning rate in its state (``optax.inject_hyperparams``).

    ``init`` stores the rate given here and ``update`` reads it from the state, so the
    rate is traced and vmapped, and one optimizer updates every sweep point.
    """
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


@dataclasses.dataclass(frozen=True)
class Agent:
    """The agent protocol, and the default schedule. Methods are pure and per point
    (no vmap); the loop calls them in this order:

    * :meth:`init` (the networks, from their key), then :meth:`init_draw` (the
      agent's own draws from the loop's key, after the env's);
    * each env step: :meth:`act`; the env steps; :meth:`row` makes the buffer row
      that the loop writes; :meth:`update` does all that the agent learns from the
      step (here: one Adam step on a minibatch when ``learn``, then a target copy at
      each episode's end or every ``static.target_period`` steps, then a held draw's
      next key at an episode's end);
    * each block of ``static.block_steps`` steps opens with :meth:`refit` (a no-op
      here), which may take Adam steps of its own;
    * evaluation: :meth:`greedy_action`.

    Subclasses give the Q-values and the exploration, and where they need them their
    own state, rows, refit and update.
    """

    static: Any  # ipblr_jax.config.StaticConfig
    module: nn.Module
    num_actions: int

    # The NamedTuple of what :meth:`refit` reports, one value per block.
    refit_metrics: ClassVar[type] = NoMetrics

    @property
    def options(self) -> Any:
        return self.static.options

    def init(self, key: jax.Array, obs_dim: int, hp) -> PyTree:
        """A fresh agent state: new network params, the target a copy of them."""
        del hp
        params = self.module.init(key, jnp.zeros((obs_dim,)))
        return QState(params=params, target_params=params)

    def init_draw(self, state, key: jax.Array):
        """``(state, key)``: the agent's own draws before the first step, from the
        loop's ``key``; with ``options.held_draw`` the first episode's held key (split
        off ``key``, into ``state.draw_key``), else nothing (``key`` unsplit)."""
        if not self.options.held_draw:
            return state, key
        key, key_draw = jax.random.split(key)
        return state._replace(draw_key=key_draw), key

    def init_optimizer(self, state, hp) -> PyTree:
        """The optimiser's state for the agent ``state``: Adam's on ``state.params``,
        holding the (traced) learning rate ``hp.lr``."""
        return optimizer(hp.lr).init(state.params)

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        """``[..., A]`` Q-values of the network ``params`` (online or target) with the
        rest of ``state``; ``key`` draws NoisyNet's noise (``None``: noise-free)."""
        raise NotImplementedError

    def greedy_q(self, state, obs: jax.Array) -> jax.Array:
        """Greedy values ``[..., A]`` (evaluation and the trained agent's policy)."""
        return self.q_values(state, state.params, obs)

    def greedy_action(self, state, key: jax.Array, obs: jax.Array) -> jax.Array:
        """The greedy action ``[]`` (int32) at one observation; ``key`` is there for
        an agent that breaks ties at random. Here the first of the tied actions."""
        del key
        return jnp.argmax(self.greedy_q(state, obs)).astype(jnp.int32)

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """The exploration policy's action ``[]`` for one observation ``[obs]``;
        ``key`` is the step's own (an agent that holds a draw uses its held key)."""
        raise NotImplementedError

    def hold(self, state, key: jax.Array):
        """``state`` holding the draw of ``key`` as its episode's
        (``options.held_draw``), else ``state``: to act on a chosen draw."""
        if not self.options.held_draw:
            return state
        return state._replace(draw_key=key)

    def held_key(self, state, key: jax.Array) -> jax.Array:
        """The key the exploration draws from: the episode's held one
        (``options.held_draw``) or the step's ``key``."""
        return state.draw_key if self.options.held_draw else key

    def td_loss(self, params, state, hp, batch: Batch, key):
        """Mean squared TD error (Algorithm 1 line 12, eq 4) of ``params`` on ``batch``;
        the targets use ``theta^-`` (:meth:`bootstrap_q`) and carry no gradient."""
        key_online, key_target = jax.random.split(key)
        q_all = self.q_values(state, params, batch.obs, key_online)
        q = jnp.take_along_axis(q_all, batch.action[:, None], -1)[:, 0]
        next_q = self.bootstrap_q(state, batch.next_obs, key_target)
        target = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)
        return jnp.mean((jax.lax.stop_gradient(target) - q) ** 2)

    def bootstrap_q(self, state, next_obs: jax.Array, key) -> jax.Array:
        """The TD loss's target values ``[N, A]`` at ``next_obs [N, obs]``: the target
        network's."""
        return self.q_values(state, state.target_params, next_obs, key)

    def refit(self, state, opt_state, hp, buffer, filled, key):
        """The update that opens each block (Algorithm 1 line 16 for a BLR head's
        refit; Adam steps of its own for an agent whose block is an episode): ``(state,
        opt_state, metrics, key)``, ``metrics`` a :attr:`refit_metrics`. Here a no-op
        that leaves ``key`` unsplit."""
        del hp, buffer, filled
        return state, opt_state, self.refit_metrics(), key

    def init_buffer(self, transitions: Batch) -> PyTree:
        """The empty buffer of the agent's rows, from ``transitions``, a zero
        :class:`Batch` ``[buffer_size, ...]``; here the transitions alone."""
        return transitions

    def row(self, state, key, transition: Batch):
        """``(key, row)``: the buffer row of one ``transition`` (with ``key`` left
        after any draw the row needs); here the transition alone."""
        del state
        return key, transition

    def update(self, state, opt_state, hp, key, step: Step, learn: bool):
        """All that the agent learns from one env step: ``(state, opt_state, key,
        loss)``, ``loss`` the step's mean loss (0 where it took no Adam step) and
        ``key`` the loop's, left after any draw the update needs. ``learn`` (static)
        is False during the warm-up.

        Here the default schedule: :meth:`adam_steps` (one, when ``learn``), then
        :meth:`copy_target`, then :meth:`next_draw`.
        """
        params, loss = state.params, jnp.zeros(())
        if learn:
            params, opt_state, loss = self.adam_steps(state, opt_state, hp, step, 1)
        state = self.copy_target(state._replace(params=params), step)
        return self.next_draw(state, step), opt_state, key, loss

    def adam_steps(self, state, opt_state, hp, step: Step, count: int):
        """``(params, opt_state, loss)`` after ``count`` (static) Adam steps on
        :meth:`td_loss`, each on its own minibatch of the buffer's filled rows
        (``step.key_batch``) and its own loss key (``step.key_loss``; split ``count``
        ways where ``count > 1``); ``loss`` their mean."""
        static = self.static

        def one(carry, keys):
            params, opt_state = carry
            batch = replay.sample_minibatch(
                step.buffer, step.filled, keys[0], static.batch_size
            )
            loss, grads = jax.value_and_grad(self.td_loss)(
                params, state, hp, batch, keys[1]
            )
            updates, opt_state = optimizer().update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), loss

        if count == 1:
            keys = (step.key_batch, step.key_loss)
            (params, opt_state), loss = one((state.params, opt_state), keys)
            return params, opt_state, loss
        keys = (
            jax.random.split(step.key_batch, count),
            jax.random.split(step.key_loss, count),
        )
        (params, opt_state), losses = jax.lax.scan(one, (state.params, opt_state), keys)
        return params, opt_state, jnp.mean(losses)

    def copy_target(self, state, step: Step):
        """Algorithm 1 line 18: ``theta^- <- theta`` at every episode end, or every
        ``static.target_period`` env steps where that is set."""
        if self.static.target_period is None:
            copy = step.done
        else:
            copy = step.step % self.static.target_period == 0
        target = jax.tree.map(
            lambda new, old: jnp.where(copy, new, old),
            state.params,
            state.target_params,
        )
        return state._replace(target_params=target)

    def next_draw(self, state, step: Step):
        """With ``options.held_draw``: at an episode's end the next episode's held key,
        the step's ``key_act`` (which the held draw left unused); else ``state``."""
        if not self.options.held_draw:
            return state
        return state._replace(
            draw_key=select_key(step.done, step.key_act, state.draw_key)
        )


def select_key(pred, on_true: jax.Array, on_false: jax.Array) -> jax.Array:
    """``jnp.where`` for typed PRNG keys (through their raw data)."""
    data = jnp.where(pred, jax.random.key_data(on_true), jax.random.key_data(on_false))
    return jax.random.wrap_key_data(data, impl=jax.random.key_impl(on_true))
