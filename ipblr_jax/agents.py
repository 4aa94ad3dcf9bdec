"""The four agents of one family, as pure per-seed functions (no vmap here).

``ipblr`` and ``bdqn`` are one BLR agent whose prior (``informative`` / ``zero``) and beta
rule (``fixed`` / ``paper`` / ``mackay``) are config values; ``noisynet`` and ``dqn`` share
the torso shape. The agent kind is static, so the Python ``if`` below picks code at trace
time; nothing is chosen by ``lax.cond``.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from ipblr_jax import blr
from ipblr_jax.config import HParams, StaticConfig
from ipblr_jax.networks import NoisyQNetwork, QNetwork, Torso
from ipblr_jax.targets import td_targets


class Batch(NamedTuple):
    """Transitions ``(s_t, a_t, r_t, s_{t+1}, terminated)``; ``[N, ...]`` fields."""

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    terminated: jax.Array


class HeadMetrics(NamedTuple):
    """One BLR update's diagnostics (NaN for agents without a BLR head)."""

    beta: jax.Array
    mse_prior: jax.Array  # ||y - Phi m_p||^2 / M
    mse_first: jax.Array  # after the first posterior update (at the warm-start beta)
    mse_last: jax.Array  # after the last iteration (at the returned beta)
    trace: jax.Array  # Tr(Phi S' Phi^T), pooled over actions
    kl_posterior_prior: jax.Array  # summed over actions
    kl_predictive: jax.Array  # mean over the M rows
    failed: jax.Array  # 1 where a non-finite result was rejected


def network(static: StaticConfig, num_actions: int):
    """The flax module of the agent: the torso for BLR agents, else a Q-network."""
    if static.is_blr:
        return Torso(static.hidden, static.feature_dim, static.activation)
    if static.agent == "noisynet":
        return NoisyQNetwork(
            static.hidden,
            static.feature_dim,
            static.activation,
            num_actions,
            static.noisy_sigma_0,
        )
    return QNetwork(static.hidden, static.feature_dim, static.activation, num_actions)


def optimizer(learning_rate) -> optax.GradientTransformation:
    # The learning rate lives in the optimizer state, so it can be traced and vmapped.
    return optax.inject_hyperparams(optax.adam)(learning_rate=learning_rate)


def initial_posterior(
    static: StaticConfig, num_actions: int, sigma
) -> blr.BLRPosterior:
    """The prior ``N(0, sigma^2 I)`` per action, before any BLR update."""
    shape = (num_actions, static.feature_dim)
    eye = jnp.broadcast_to(jnp.eye(static.feature_dim), shape + (static.feature_dim,))
    stddev = jnp.full(shape, sigma, jnp.float32)
    return blr.BLRPosterior(
        mean=jnp.zeros(shape), cov=eye * sigma**2, eigvecs=eye, stddev=stddev
    )


def greedy_q(static, module, params, posterior: blr.BLRPosterior, obs) -> jax.Array:
    """Greedy values ``[..., A]``: the posterior mean head, or the noise-free network."""
    if static.is_blr:
        return module.apply(params, obs) @ posterior.mean.T
    return module.apply(params, obs)


def epsilon(hp: HParams, step) -> jax.Array:
    """dqn's linearly decayed epsilon at env step ``step``."""
    frac = jnp.clip(1 - step / hp.eps_decay_steps, 0, 1)
    return hp.eps_end + (hp.eps_start - hp.eps_end) * frac


def act(
    static, module, params, posterior, hp, step, key, obs, num_actions
) -> jax.Array:
    """The exploration policy's action ``[]`` for one observation ``[obs]``."""
    if static.is_blr:
        # Algorithm 1 lines 6-7: a Thompson draw every step, greedy w.r.t. w_a^T phi(s).
        w = blr.thompson_sample(key, posterior)
        return jnp.argmax(w @ module.apply(params, obs)).astype(jnp.int32)
    if static.agent == "noisynet":
        return jnp.argmax(module.apply(params, obs, key)).astype(jnp.int32)
    key_explore, key_action = jax.random.split(key)
    greedy = jnp.argmax(module.apply(params, obs)).astype(jnp.int32)
    random_action = jax.random.randint(key_action, (), 0, num_actions, jnp.int32)
    explore = jax.random.uniform(key_explore) < epsilon(hp, step)
    return jnp.where(explore, random_action, greedy)


def td_loss(static, module, params, target_params, posterior, hp, batch: Batch, key):
    """Mean squared TD error on a minibatch; the BLR head is held at the posterior mean."""
    if static.is_blr:
        # Algorithm 1 line 12 and eq (4): w fixed at m, targets from m and theta^-.
        q = jnp.sum(module.apply(params, batch.obs) * posterior.mean[batch.action], -1)
        next_q = module.apply(target_params, batch.next_obs) @ posterior.mean.T
    elif static.agent == "noisynet":
        key_online, key_target = jax.random.split(key)
        q_all = module.apply(params, batch.obs, key_online)
        q = jnp.take_along_axis(q_all, batch.action[:, None], -1)[:, 0]
        next_q = module.apply(target_params, batch.next_obs, key_target)
    else:
        q = jnp.take_along_axis(
            module.apply(params, batch.obs), batch.action[:, None], -1
        )
        q = q[:, 0]
        next_q = module.apply(target_params, batch.next_obs)
    target = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)
    return jnp.mean((jax.lax.stop_gradient(target) - q) ** 2)


def head_update(
    static: StaticConfig,
    module,
    params,
    target_params,
    posterior: blr.BLRPosterior,
    beta,
    hp: HParams,
    batch: Batch,
) -> tuple[blr.BLRPosterior, jax.Array, HeadMetrics]:
    """Algorithm 1 line 16: refit the per-action BLR head on a fresh training set.

    Targets are recomputed with the current mean and the target features, features with
    the current torso. A non-finite result keeps the previous posterior and beta and is
    counted in ``failed``.
    """
    num_actions = posterior.mean.shape[0]
    phi = module.apply(params, batch.obs)  # [M, D]
    next_q = module.apply(target_params, batch.next_obs) @ posterior.mean.T  # [M, A]
    y = td_targets(batch.reward, batch.terminated, hp.gamma, next_q)
    mask = jax.nn.one_hot(batch.action, num_actions, dtype=phi.dtype).T  # [A, M]
    phi_a = jnp.broadcast_to(phi, (num_actions,) + phi.shape)
    y_a = jnp.broadcast_to(y, mask.shape)
    prior_mean = (
        posterior.mean
        if static.prior == "informative"
        else jnp.zeros_like(posterior.mean)
    )
    adaptive = static.beta_rule != "fixed"
    new_beta, new_posterior, history = blr.beta_fixed_point(
        phi_a,
        y_a,
        prior_mean,
        hp.sigma,
        beta if adaptive else hp.beta,
        num_iters=static.num_iters if adaptive else 0,
        rule=static.beta_rule if adaptive else "paper",
        mask=mask,
        beta_min=static.beta_min,
        beta_max=static.beta_max,
    )
    kl_rows = blr.kl_predictive(phi_a, new_posterior, prior_mean, hp.sigma, new_beta)
    metrics = HeadMetrics(
        beta=new_beta,
        mse_prior=history.prior_mse,
        mse_first=history.mse[0],
        mse_last=history.mse[-1],
        trace=history.trace[-1],
        kl_posterior_prior=jnp.sum(
            blr.kl_posterior_prior(new_posterior, prior_mean, hp.sigma)
        ),
        kl_predictive=jnp.sum(kl_rows * mask) / jnp.maximum(jnp.sum(mask), 1),
        failed=jnp.zeros((), jnp.int32),
    )
    finite = jnp.all(
        jnp.array([jnp.all(jnp.isfinite(leaf)) for leaf in (new_beta, *new_posterior)])
    )
    posterior = jax.tree.map(
        lambda n, o: jnp.where(finite, n, o), new_posterior, posterior
    )
    beta = jnp.where(finite, new_beta, beta)
    return posterior, beta, metrics._replace(failed=(~finite).astype(jnp.int32))


def no_head_metrics() -> HeadMetrics:
    nan = jnp.full((), jnp.nan, jnp.float32)
    return HeadMetrics(nan, nan, nan, nan, nan, nan, nan, jnp.zeros((), jnp.int32))
