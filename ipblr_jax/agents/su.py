"""``su``: Successor Uncertainties (Janz et al., NeurIPS 2019; arXiv 1810.06530).

The Bayesian linear regression is on the reward, ``r(s, a) = phi(s, a)^T w + noise``
(one regression over every state and action), and the successor features
``psi(s, a)``, learned by TD, carry it to the values: ``Q(s, a) = psi(s, a)^T w``. One
draw of ``w`` is one Q function, consistent across every state and action; it is
drawn at the start of each episode and held, bit for bit, until the episode ends.

As the authors' code does (``DavidJanz/successor_uncertainties_tabular``):

* two networks, ``phi`` and ``psi``, each ``[..., obs] -> [..., A, D]``;
* three losses, summed: the reward's squared error ``(phi(s, a)^T w - r)^2`` (trains
  ``phi`` and ``w``), the successor features' TD loss (Huber; ``phi`` held fixed in its
  target; trains ``psi``) and a Q loss (Huber on ``psi(s, a)^T w``; trains ``psi`` and
  ``w``);
* the mean of ``w`` is the one SGD trains (``mean=sgd``), or the regression's own
  posterior mean (``mean=posterior``); the covariance is always the regression's, a
  rank-one update at every env step (:func:`ipblr_jax.blr.rank_one_update`) with
  ``phi`` as it was at the visit and a fixed noise variance;
* the successor features bootstrap with the policy that takes each action with the
  frequency with which it is the argmax over ``policy_samples`` draws of
  ``N(Q(s', a), (policy_scale sd(s', a))^2)``, ``sd^2 = psi^T Sigma psi``: nearly the
  greedy policy on the mean for a small scale (0.01 in master's DeepSea spec);
* evaluation is greedy on the mean.

By default su differs from that code where the library's shared choices go another
way; the options ``psi``, ``ties``, ``target_net``, ``schedule``, ``block`` and
``phi_init`` of :class:`SUOptions` give the tabular code's choice instead, each named
there with its source file, and :data:`AUTHORS` is the whole of the authors' DeepSea
protocol as run keys (``python -m experiments.deepsea authors`` runs it).

Dimension letters: ``N`` batch, ``A`` actions, ``D`` features.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import chex
import jax
import jax.numpy as jnp
import optax
from flax import linen as nn

from ipblr_jax import blr, blr_posterior
from ipblr_jax.agents.base import (
    Agent,
    AgentOptions,
    Batch,
    Family,
    PyTree,
    Step,
)
from ipblr_jax.envs import one_hot_width
from ipblr_jax.networks import (
    ACTIVATIONS,
    input_layer,
    is_index,
    lookup_rows,
    obs_batch_shape,
)
from ipblr_jax.options import check_choice, check_int, check_number

MEANS = ("sgd", "posterior")
PRIORS = ("informative", "zero")
PSIS = ("mlp", "table", "one_plus", "local")
ONE_HOT_PSIS = ("table", "local")  # the psis that read a state's one-hot row
TIES = ("first", "random")
TARGET_NETS = ("copied", "online")
SCHEDULES = ("step", "episode")
BLOCKS = ("steps", "episode")
PHI_INITS = ("lecun", "authors")
# The tabular code's tie-breaking noise: uniform in +-1e-5, added before every argmax
# (core/policies.py, _argmax_stochastic).
TIE_NOISE = 1e-5
# The envs whose every episode lasts the same env steps (DeepSea: N, or its episode
# limit where that is shorter): the only ones where a block can be an episode.
FIXED_LENGTH = ("DeepSea-bsuite",)


@dataclasses.dataclass(frozen=True)
class SUOptions(AgentOptions):
    """su's static options.

    Attributes:
        mean: the mean of ``w``: sgd (the weights that the reward and Q losses train:
            the authors') or posterior (the reward regression's own posterior mean).
        prior: the prior of each rank-one update of the regression: informative (the
            last posterior, mean and covariance: exact sequential Bayes) or zero (the
            last covariance with a zero mean, so the regression's mean holds the last
            row only); the covariance is the same under both, and with ``mean=sgd``
            the option changes nothing.
        policy_samples: the draws of Q whose argmax frequencies make the policy that
            the successor features bootstrap with (the authors': 20).
        sgd_steps: K, the Adam steps, each on its own minibatch, that ``schedule``
            takes after each env step or at each episode's end (1: the library's
            schedule; the authors' are 40 at each episode's end,
            ``specs/deepsea_su.json`` ``n_grad_steps`` and ``run/inner_loops.py``
            ``sf_train_iter``).
        psi: the successor features: mlp (the library's: ``obs -> hidden (ReLU) -> A
            x D``, linear out) or table (the authors' default and DeepSea runs, where
            ``use_network`` is off: ``models/temporal_difference.py`` ``_Psi``, a
            bias-free linear map from the one-hot state to ``A x D``, every weight
            initialised to 1, so that a pair never visited keeps ``psi = 1``), or
            one of two networks that start where the table does, ``psi = 1 +
            f(obs)`` (:class:`_OnePlus`): one_plus (``f`` an MLP whose output
            layer starts at zero) or local (``f = W tanh(E[s])``, ``E``'s per-cell
            rows starting at zero, so a state never visited keeps ``psi = 1``); a
            table and local only on an env with one-hot observations (DeepSea).
        ties: how an argmax tie is broken: first (the lowest action, ``jnp.argmax``)
            or random (the authors': uniform noise in ``+-1e-5`` added before the
            argmax, ``core/policies.py`` ``_argmax_stochastic``) in acting, in the
            greedy action and in the bootstrap policy's draws.
        target_net: what the losses bootstrap from: copied (the target networks,
            ``target_params``, copied at each episode's end or every
            ``target_period`` steps) or online (the authors': the online networks,
            held fixed in the targets, no copies; ``models/nn/losses_functional.py``
            and ``config.py`` ``get_loss``, one model).
        schedule: when the ``sgd_steps`` Adam steps are taken: step (after each env
            step, the library's) or episode (the authors', ``core/player.py`` and
            ``run/inner_loops.py``: at each episode's end and none during it, the next
            episode's draw of ``w`` after them; su's block is then one episode, so
            only on an env whose episodes all last the same steps, DeepSea, with a
            warm-up of whole episodes).
        block: the loop's block (its chunks, evaluations and stops come at block
            ends): steps (the shared 2,000 env steps) or episode (one episode, on an
            env whose episodes all last the same steps, DeepSea, with a warm-up of
            whole episodes; so that a greedy test can come every so many episodes);
            null: episode under ``schedule=episode`` (which needs it), else steps.
        phi_init: phi's initialisation: lecun (flax's default: lecun normal kernels,
            zero biases) or authors (``models/nn/utils.py`` ``folded_init`` on both of
            ``_R``'s layers: ``|Xavier normal|`` kernels, and PyTorch's default
            biases, uniform in ``+-1 / sqrt(fan_in)``, so that phi starts dense and
            positive); psi's initialisation is ``psi``'s.
    """

    mean: str = "sgd"
    prior: str = "informative"
    policy_samples: int = 20
    sgd_steps: int = 1
    psi: str = "mlp"
    ties: str = "first"
    target_net: str = "copied"
    schedule: str = "step"
    phi_init: str = "lecun"
    block: str | None = None

    def __post_init__(self) -> None:

        check_choice("mean", self.mean, MEANS)
        check_choice("prior", self.prior, PRIORS)
        check_int("policy_samples", self.policy_samples, 1)
        check_int("sgd_steps", self.sgd_steps, 1)
        check_choice("psi", self.psi, PSIS)
        check_choice("ties", self.ties, TIES)
        check_choice("target_net", self.target_net, TARGET_NETS)
        check_choice("schedule", self.schedule, SCHEDULES)
        check_choice("phi_init", self.phi_init, PHI_INITS)
        if self.block is not None:
            check_choice("block", self.block, BLOCKS)
        if self.schedule == "episode" and self.block == "steps":
            raise ValueError(
                "schedule=episode needs block=episode (or null): its Adam steps open "
                "each episode's block"
            )

    @property
    def episode_block(self) -> bool:
        """Whether a block is one episode (``block``, resolved)."""
        if self.block is None:
            return self.schedule == "episode"
        return self.block == "episode"

    def block_steps_in(self, static) -> int:
        """One episode (:func:`episode_steps`) where :attr:`episode_block`; else the
        default block."""
        if self.episode_block:
            return episode_steps(static)
        return super().block_steps_in(static)

    def check_warmup(self, static) -> None:
        """``ValueError`` unless ``static.warmup`` (an int) is at least one env step:
        su samples its minibatches with replacement, so it learns from fewer rows
        than a batch (the authors' from the first episode's end; the whole episodes
        of ``schedule=episode`` are :meth:`check`'s)."""
        if static.warmup < 1:
            raise ValueError(f"warmup must be an integer >= 1, got {static.warmup!r}")

    def check(self, static) -> None:
        """``ValueError`` for ``psi=table`` on an env without one-hot observations,
        and for a block of one episode (``schedule=episode``, ``block=episode``) on
        an env whose episodes can end early or with a warm-up that is not whole
        episodes."""
        env = static.env_id
        if self.psi in ONE_HOT_PSIS and one_hot_width(static.env) is None:
            raise ValueError(
                f"psi={self.psi} needs an env with one-hot observations (DeepSea); "
                f"{env} has none"
            )
        if not self.episode_block:
            return
        what = "schedule=episode" if self.schedule == "episode" else "block=episode"
        if env not in FIXED_LENGTH:
            raise ValueError(
                f"{what} needs an env whose episodes all last the same steps "
                f"(DeepSea); {env}'s can end early"
            )
        length = episode_steps(static)
        if static.warmup % length:
            raise ValueError(
                f"{what} needs a warmup of whole episodes (a multiple of "
                f"{env}'s {length} steps), got {static.warmup}"
            )


def episode_steps(static) -> int:
    """The env steps of every episode of a fixed-length env (:data:`FIXED_LENGTH`):
    DeepSea's N, or its episode limit where that is shorter."""
    return min(static.env.options.size, static.max_steps_in_episode)


class SUHParams(NamedTuple):
    """su's traced options.

    Attributes:
        prior_precision: the precision of the regression's prior ``N(0, I /
            prior_precision)`` (the authors' ``prior``: on their master named a
            variance but used as a precision, ``models/linear_uncertainty.py``; their
            pull request 1, merge ``0b619d3``, reads it as a variance; 1 on DeepSea,
            ``specs/deepsea_su.json``, where the readings agree).
        noise_variance: the reward regression's fixed noise variance (the authors'
            master: 1, ``models/linear_uncertainty.py`` ``scale = 1 + phi^T Sigma
            phi``; pull request 1: ``policy_arg``, 5 in its DeepSea spec).
        policy_scale: the scale of the bootstrap policy's draws' spread, >= 0 (the
            authors' master: ``policy_arg``, ``core/policies.py``
            ``ThompsonPolicy.forward``, 0.01 in master's DeepSea spec, 5 in the
            authors' runs of master that solve DeepSea to N = 50; pull request 1:
            1, unscaled; 0: greedy on the mean).
    """

    prior_precision: jax.Array | float = 1.0
    noise_variance: jax.Array | float = 1.0
    policy_scale: jax.Array | float = 0.01

    def validate(self) -> None:

        check_number("prior_precision", self.prior_precision, lambda v: v > 0, "> 0")
        check_number("noise_variance", self.noise_variance, lambda v: v > 0, "> 0")
        check_number("policy_scale", self.policy_scale, lambda v: v >= 0, ">= 0")


class SUState(NamedTuple):
    """su's networks, its regression and its held draw.

    Attributes:
        params: ``{"net": phi and psi, "w": [D]}`` (``mean=sgd``; ``"net"`` alone with
            ``mean=posterior``).
        target_params: the same, ``theta^-``, for the TD targets (``target_net=online``:
            the initial params, never copied nor read).
        posterior: the reward regression ``N(m, Sigma)``: ``mean [D]``, a factor
            ``eigvecs [D, D]`` and ``stddev [D]``, ``Sigma = F diag(stddev^2) F^T``.
        draw: ``[D]`` this episode's ``w~``, drawn when the last one ended
            (``schedule=episode``: at the block's start, after its Adam steps).
    """

    params: PyTree
    target_params: PyTree
    posterior: blr.BLRPosterior
    draw: jax.Array


class _Features(nn.Module):
    """An MLP ``[..., obs] -> [..., A, D]``: hidden (ReLU), then ``A * D`` outputs
    with ``activation`` (None: linear); indices in on one-hot envs."""

    hidden: int
    features: int
    num_actions: int
    activation: str | None
    one_hot_width: int | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = nn.relu(input_layer(self.hidden, self.one_hot_width)(obs))
        x = nn.Dense(self.num_actions * self.features, name="out")(x)
        if self.activation is not None:
            x = ACTIVATIONS[self.activation](x)
        return x.reshape((*x.shape[:-1], self.num_actions, self.features))


class _Table(nn.Module):
    """The tabular successor features ``[..., W] -> [..., A, D]`` (or ``[...]``
    indices): a bias-free linear map from the one-hot state, ``kernel [W, A * D]``,
    every entry initialised to 1; an index takes its kernel row (``W``, the all-zeros
    observation, gives zeros), a float row the matmul, with the same params."""

    features: int
    num_actions: int
    one_hot_width: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        shape = (self.one_hot_width, self.num_actions * self.features)
        kernel = self.param("kernel", nn.initializers.ones_init(), shape)
        x = lookup_rows(kernel, obs) if is_index(obs) else obs @ kernel
        return x.reshape((*x.shape[:-1], self.num_actions, self.features))


class _OnePlus(nn.Module):
    """Successor features that start where the table's do: ``psi = 1 + f(obs)``,
    ``[..., obs] -> [..., A, D]``.

    * ``local=False`` (``psi=one_plus``): ``f`` an MLP (hidden, ReLU, then ``A * D``)
      whose output layer, kernel and bias, starts at zero, so every pair starts at
      ``psi = 1``; its layers are shared by every state, so a visit moves ``psi``
      at the states never visited too.
    * ``local=True`` (``psi=local``, one-hot envs): ``f = W tanh(E[s])``, ``E [W,
      hidden]`` one row per cell starting at zero, no biases, ``W`` lecun normal: a
      state's row gets a gradient only once the state is in a minibatch, so every
      pair of a state never visited keeps ``psi = 1`` exactly, as in the table,
      while the visited states share ``W``.
    """

    hidden: int
    features: int
    num_actions: int
    one_hot_width: int | None
    local: bool

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        width = self.num_actions * self.features
        if self.local:
            shape = (self.one_hot_width, self.hidden)
            rows = self.param("rows", nn.initializers.zeros_init(), shape)
            x = jnp.tanh(lookup_rows(rows, obs) if is_index(obs) else obs @ rows)
            x = nn.Dense(width, use_bias=False, name="out")(x)
        else:
            x = nn.relu(input_layer(self.hidden, self.one_hot_width)(obs))
            zeros = nn.initializers.zeros_init()
            x = nn.Dense(width, kernel_init=zeros, bias_init=zeros, name="out")(x)
        x = 1 + x
        return x.reshape((*x.shape[:-1], self.num_actions, self.features))


class SUNetwork(nn.Module):
    """The two networks: ``phi`` (the reward's features, last activation from the
    config) and ``psi`` (the successor features, linear out: an MLP, or with
    ``psi_kind="table"`` a :class:`_Table` on a one-hot env, or :class:`_OnePlus`
    with ``one_plus`` or ``local``)."""

    hidden: int
    features: int
    activation: str
    num_actions: int
    one_hot_width: int | None = None
    psi_kind: str = "mlp"

    def setup(self) -> None:
        width = (self.hidden, self.features, self.num_actions)
        self.phi_net = _Features(*width, self.activation, self.one_hot_width)
        if self.psi_kind == "table":
            self.psi_net = _Table(self.features, self.num_actions, self.one_hot_width)
        elif self.psi_kind in ("one_plus", "local"):
            local = self.psi_kind == "local"
            self.psi_net = _OnePlus(*width, self.one_hot_width, local)
        else:
            self.psi_net = _Features(*width, None, self.one_hot_width)

    def __call__(self, obs: jax.Array) -> tuple[jax.Array, jax.Array]:
        """``(phi, psi)``, each ``[..., A, D]``."""
        return self.phi_net(obs), self.psi_net(obs)

    def phi(self, obs: jax.Array) -> jax.Array:
        return self.phi_net(obs)

    def psi(self, obs: jax.Array) -> jax.Array:
        return self.psi_net(obs)


def huber(error: jax.Array) -> jax.Array:
    """The mean Huber loss (delta 1) of ``error``: PyTorch's ``smooth_l1_loss``."""
    return jnp.mean(optax.huber_loss(error, delta=1.0))


def successor_td_loss(psi_sa, phi_sa, psi_next, next_policy, terminated, gamma):
    """The successor features' TD loss: the mean Huber error of ``psi(s, a) [N, D]``
    against ``phi(s, a) + gamma (1 - terminated) sum_a' pi(a' | s') psi^-(s', a')``.

    ``phi_sa [N, D]``, ``psi_next [N, A, D]`` and ``next_policy [N, A]`` (rows sum to
    one) make the target, which carries no gradient.
    """
    chex.assert_equal_shape([psi_sa, phi_sa])
    chex.assert_rank(psi_next, 3)
    chex.assert_equal_shape([next_policy, psi_next[..., 0]])
    expected = jnp.sum(next_policy[..., None] * psi_next, axis=1)  # [N, D]
    continues = gamma * (1 - jnp.asarray(terminated, psi_sa.dtype))
    target = phi_sa + continues[:, None] * expected
    return huber(psi_sa - jax.lax.stop_gradient(target))


def argmax(values: jax.Array, key: jax.Array | None = None) -> jax.Array:
    """``[...]`` int32 the argmax of ``values [..., A]`` over its last axis: ties to
    the first action (``key`` None), or broken at random by the authors' uniform
    noise in ``+-TIE_NOISE`` added first (``core/policies.py``,
    ``_argmax_stochastic``)."""
    if key is not None:
        noise = jax.random.uniform(
            key, values.shape, values.dtype, -TIE_NOISE, TIE_NOISE
        )
        values = values + noise
    return jnp.argmax(values, axis=-1).astype(jnp.int32)


def bootstrap_policy(
    key, q: jax.Array, stddev: jax.Array, samples: int, key_ties=None
) -> jax.Array:
    """``[N, A]`` the frequency with which each action is the argmax over ``samples``
    draws of ``N(q, stddev^2)`` (independent per action), ``q, stddev [N, A]``; each
    draw's ties to its first action, or (``key_ties``) broken at random
    (:func:`argmax`)."""
    chex.assert_equal_shape([q, stddev])
    noise = jax.random.normal(key, (samples, *q.shape), q.dtype)
    draws = q + stddev * noise  # [samples, N, A]
    if key_ties is None:
        best = jnp.argmax(draws, axis=-1)  # [samples, N]
    else:
        best = argmax(draws, key_ties)
    return jnp.mean(jax.nn.one_hot(best, q.shape[-1], dtype=q.dtype), axis=0)


def authors_phi(key: jax.Array, layers: PyTree) -> PyTree:
    """phi's layers ``{name: {"kernel": [fan_in, fan_out], "bias": [fan_out]}}``
    re-drawn as the authors' ``folded_init`` leaves them (``models/nn/utils.py``,
    on every layer of ``_R``): ``|N(0, 2 / (fan_in + fan_out))|`` kernels (PyTorch's
    ``xavier_normal_``, untruncated, then the absolute value) and PyTorch's default
    ``nn.Linear`` biases, uniform in ``+-1 / sqrt(fan_in)``."""
    out = {}
    for name, key_layer in zip(
        sorted(layers), jax.random.split(key, len(layers)), strict=True
    ):
        kernel, bias = layers[name]["kernel"], layers[name]["bias"]
        fan_in, fan_out = kernel.shape
        key_kernel, key_bias = jax.random.split(key_layer)
        std = jnp.sqrt(2.0 / (fan_in + fan_out))
        normal = jax.random.normal(key_kernel, kernel.shape, kernel.dtype)
        bound = 1 / jnp.sqrt(jnp.asarray(fan_in, bias.dtype))
        out[name] = {
            "kernel": jnp.abs(std * normal),
            "bias": jax.random.uniform(key_bias, bias.shape, bias.dtype, -bound, bound),
        }
    return out


def _pick(values: jax.Array, action: jax.Array) -> jax.Array:
    """``values [N, A, D]`` at ``action [N]``: ``[N, D]``."""
    return jnp.take_along_axis(values, action[:, None, None], axis=1)[:, 0]


@dataclasses.dataclass(frozen=True)
class SUAgent(Agent):
    """``su``: ``phi``, ``psi``, the reward regression and the held draw of ``w``."""

    def init(self, key: jax.Array, obs_dim: int, hp) -> SUState:
        """Fresh networks (``phi_init=authors``: phi's layers re-drawn by
        :func:`authors_phi`, from a key split off the networks'), ``w = 0`` (the
        authors'), the prior ``N(0, I / prior_precision)`` and the first episode's
        draw from it."""
        key_net, key_draw = jax.random.split(key)
        dim = self.static.feature_dim
        if self.options.phi_init == "authors":
            key_net, key_phi = jax.random.split(key_net)
        net = self.module.init(key_net, jnp.zeros((obs_dim,)))
        if self.options.phi_init == "authors":
            layers = net["params"]["phi_net"]
            phi = authors_phi(key_phi, layers)
            net = {**net, "params": {**net["params"], "phi_net": phi}}
        params = {"net": net}
        if self.options.mean == "sgd":
            params["w"] = jnp.zeros((dim,))
        scale = 1 / jnp.sqrt(jnp.asarray(hp.options.prior_precision, jnp.float32))
        posterior = blr.BLRPosterior(
            mean=jnp.zeros((dim,)),
            eigvecs=jnp.eye(dim),
            stddev=jnp.full((dim,), scale, jnp.float32),
        )
        draw = self.draw_w(key_draw, params, posterior)
        return SUState(params, params, posterior, draw)

    def mean_w(self, params, posterior: blr.BLRPosterior) -> jax.Array:
        """``[D]`` the mean of ``w``: SGD's (``params["w"]``) or the regression's
        (a constant to the losses)."""
        if self.options.mean == "sgd":
            return params["w"]
        return jax.lax.stop_gradient(posterior.mean)

    def draw_w(self, key, params, posterior: blr.BLRPosterior) -> jax.Array:
        """``[D]`` a draw ``w~ ~ N(mean_w, Sigma)``."""
        centred = posterior._replace(mean=self.mean_w(params, posterior))
        return blr_posterior.thompson_sample(key, centred)

    def psi(self, params, obs: jax.Array) -> jax.Array:
        """``[..., A, D]`` the successor features of ``params``."""
        return self.module.apply(params["net"], obs, method=SUNetwork.psi)

    def q_values(self, state, params, obs, key=None) -> jax.Array:
        """``[..., A]`` ``psi(s, a)^T`` the mean of ``w``."""
        del key
        return self.psi(params, obs) @ self.mean_w(params, state.posterior)

    def tie_key(self, key: jax.Array) -> jax.Array | None:
        """The key that breaks an argmax's ties (:func:`argmax`): ``key`` with
        ``ties=random``, else None (ties to the first action, ``key`` unused)."""
        return key if self.options.ties == "random" else None

    def act(self, state, hp, step, key, obs) -> jax.Array:
        """Greedy on the episode's draw, ``argmax_a psi(s, a)^T w~`` ``[]`` (int32);
        ``ties=random`` breaks its ties with the step's ``key``, else ``key`` is
        unused."""
        del hp, step
        chex.assert_equal(obs_batch_shape(obs), ())
        q = self.psi(state.params, obs) @ state.draw
        return argmax(q, self.tie_key(key))

    def greedy_action(self, state, key: jax.Array, obs: jax.Array) -> jax.Array:
        """Greedy on the mean, ``argmax_a psi(s, a)^T mean(w)`` ``[]`` (int32), its
        ties broken with ``key`` under ``ties=random``."""
        return argmax(self.greedy_q(state, obs), self.tie_key(key))

    def q_stddev(self, posterior: blr.BLRPosterior, psi: jax.Array) -> jax.Array:
        """``[..., A]`` ``sqrt(psi^T Sigma psi)`` for ``psi [..., A, D]``."""
        factor = posterior.eigvecs * posterior.stddev  # F diag(stddev)
        coords = jnp.einsum("...d,de->...e", psi, factor)
        return jnp.sqrt(jnp.sum(coords**2, axis=-1))

    def td_loss(self, params, state, hp, batch: Batch, key):
        """The reward loss, the successor features' TD loss and the Q loss, summed.

        The targets use the target networks (and their ``w`` under ``mean=sgd``), or
        with ``target_net=online`` the online ones, ``params`` held fixed; the
        successor features bootstrap with :func:`bootstrap_policy` on the target's
        Q and spread (``ties=random``: its draws' ties broken with a key split off
        ``key``).
        """
        phi_all, psi_all = self.module.apply(params["net"], batch.obs)
        phi_sa = _pick(phi_all, batch.action)  # [N, D]
        psi_sa = _pick(psi_all, batch.action)
        w = self.mean_w(params, state.posterior)
        reward_loss = jnp.mean((phi_sa @ w - batch.reward) ** 2)
        if self.options.target_net == "online":
            target = jax.lax.stop_gradient(params)
        else:
            target = state.target_params
        psi_next = self.psi(target, batch.next_obs)  # [N, A, D]
        q_next = psi_next @ self.mean_w(target, state.posterior)  # [N, A]
        stddev = hp.options.policy_scale * self.q_stddev(state.posterior, psi_next)
        key_ties = None
        if self.options.ties == "random":
            key, key_ties = jax.random.split(key)
        samples = self.options.policy_samples
        policy = bootstrap_policy(key, q_next, stddev, samples, key_ties)
        sf_loss = successor_td_loss(
            psi_sa,
            jax.lax.stop_gradient(phi_sa),
            psi_next,
            policy,
            batch.terminated,
            hp.gamma,
        )
        continues = hp.gamma * (1 - batch.terminated.astype(q_next.dtype))
        q_target = batch.reward + continues * jnp.max(q_next, axis=-1)
        q_loss = huber(psi_sa @ w - jax.lax.stop_gradient(q_target))
        return reward_loss + sf_loss + q_loss

    def update(self, state, opt_state, hp, key, step: Step, learn: bool):
        """su's update from one env step: :meth:`observe` (the regression's rank-one
        update, and the next episode's draw where this one ended), then, when
        ``learn``, ``sgd_steps`` Adam steps, each on its own minibatch, then the
        target copy (at the episode's end, or on ``target_period``).

        ``schedule=episode``: no Adam step here (``loss`` 0), and once learning the
        next episode's draw is :meth:`refit`'s, after its Adam steps (in the warm-up
        it is drawn here, as under ``schedule=step``). ``target_net=online``: no copy.
        """
        per_step = self.options.schedule == "step"
        redraw = per_step or not learn
        state, key = self.observe(
            state, hp, key, step.transition, step.done, redraw=redraw
        )
        params, loss = state.params, jnp.zeros(())
        if learn and per_step:
            count = self.options.sgd_steps
            params, opt_state, loss = self.adam_steps(state, opt_state, hp, step, count)
        state = state._replace(params=params)
        if self.options.target_net == "copied":
            state = self.copy_target(state, step)
        return state, opt_state, key, loss

    def refit(self, state, opt_state, hp, buffer, filled, key):
        """The block's opening update: with ``schedule=episode`` (a block is one
        episode) ``sgd_steps`` Adam steps, each on its own minibatch of the
        buffer's ``filled`` rows (with replacement, so from fewer rows than a batch
        too), then this episode's draw of ``w`` from the updated params and the
        posterior; the keys are split off ``key``. Else the no-op."""
        if self.options.schedule != "episode":
            return super().refit(state, opt_state, hp, buffer, filled, key)
        key, key_batch, key_loss, key_draw = jax.random.split(key, 4)
        # adam_steps reads a Step's buffer, filled rows and two keys, nothing else.
        step = Step(
            transition=None,
            done=None,
            step=None,
            buffer=buffer,
            filled=filled,
            key_act=None,
            key_batch=key_batch,
            key_loss=key_loss,
        )
        count = self.options.sgd_steps
        params, opt_state, _ = self.adam_steps(state, opt_state, hp, step, count)
        draw = self.draw_w(key_draw, params, state.posterior)
        state = state._replace(params=params, draw=draw)
        return state, opt_state, self.refit_metrics(), key

    def observe(self, state, hp, key, transition: Batch, done, redraw: bool = True):
        """After each env step: the regression's rank-one update with the row
        ``(phi(s, a), r)``, ``phi`` of the current (pre-update) params, and, where the
        episode ended (``done``) and ``redraw`` (static), the next episode's draw
        from the updated posterior; elsewhere the draw is kept bit for bit (and
        without ``redraw``, ``key`` is returned unsplit)."""
        phi = self.module.apply(
            state.params["net"], transition.obs, method=SUNetwork.phi
        )
        phi_sa = phi[transition.action]  # [D]
        prior_mean = None
        if self.options.prior == "zero":
            prior_mean = jnp.zeros_like(state.posterior.mean)
        posterior = blr.rank_one_update(
            state.posterior,
            jax.lax.stop_gradient(phi_sa),
            transition.reward,
            1 / hp.options.noise_variance,
            prior_mean,
        )
        if not redraw:
            return state._replace(posterior=posterior), key
        key, key_draw = jax.random.split(key)
        fresh = self.draw_w(key_draw, state.params, posterior)
        draw = jnp.where(done, fresh, state.draw)
        return state._replace(posterior=posterior, draw=draw), key


# The authors' tabular DeepSea protocol (``successor_uncertainties_tabular``: its
# ``specs/deepsea_su.json``, ``config.py``'s defaults and its DeepSea env's
# ``default_args``), as run keys over su's DeepSea presets (their 20 features, batch
# 100, replay 10,000): the table psi, random ties, online targets, 40 Adam steps at
# each episode's end and none within it, their phi initialisation, gamma 1 (the env's
# default_args, merged after the arguments) and their prior 1. With a warm-up of one
# episode (``warmup=N``: they learn from the first episode's end, with replacement)
# and a reading of the noise and the spread (``noise_variance``, ``policy_scale``:
# master's 1 and policy_arg, their runs at 5; master's spec 0.01; pull request 1's
# policy_arg and 1), these are the whole protocol: ``experiments.deepsea.authors``.
AUTHORS = {
    "psi": "table",
    "ties": "random",
    "target_net": "online",
    "schedule": "episode",
    "sgd_steps": 40,
    "phi_init": "authors",
    "gamma": 1.0,
    "prior_precision": 1.0,
}


def make(static, num_actions: int, one_hot_width: int | None) -> SUAgent:
    module = SUNetwork(
        static.hidden,
        static.feature_dim,
        static.activation,
        num_actions,
        one_hot_width,
        static.options.psi,
    )
    return SUAgent(static, module, num_actions)


SU = Family(
    SUOptions,
    SUHParams,
    make,
    doc="Successor Uncertainties: a BLR on the reward, carried by successor features",
    presets={
        # The authors' Adam rate, and their Atari code's 64 successor features (its
        # output layers are A x D wide and its bootstrap policy pays A D^2 a row: at
        # the shared D = 256 it runs at 0.2x dqn's env steps on CartPole,
        # docs/performance.md). A target copy on a period, as their Atari code has
        # (update_interval), at the classic-control DQN's 500 steps (purejaxrl's and
        # CleanRL's): copied at every episode's end instead, su's successor features
        # and Q diverge on CartPole, whose early episodes are 10 steps (its loss 1e4
        # by env step 3,000, 2e9 by 100,000).
        None: {"lr": 1e-3, "feature_dim": 64, "target_period": 500},
        # The authors' DeepSea spec (successor_uncertainties_tabular,
        # specs/deepsea_su.json and config.py's defaults): 20 features, phi's hidden
        # layer as wide (ReLU), batch 100, replay 10,000; learning from the first
        # full batch.
        "DeepSea-bsuite": {
            "hidden": 20,
            "feature_dim": 20,
            "activation": "relu",
            "batch_size": 100,
            "buffer_size": 10_000,
            "warmup": 100,
            # the copy at every episode's end, N steps apart, as every agent here but
            # bootdqn (the tabular code takes its targets from the online networks)
            "target_period": None,
        },
    },
    preset_source=(
        "the authors' code (Adam 1e-3, 64 features, a target copy every 500 steps; "
        "on DeepSea their spec's sizes)"
    ),
)
