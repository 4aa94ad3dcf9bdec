"""Flax networks: the shared torso, the DQN head and the factorised NoisyNet.

Every agent uses the same MLP shape (paper Section 6.3): hidden layer 50 (ReLU), feature
layer ``D`` with a configurable last activation (``tanh`` or ``relu``), so that the BLR
agents' features ``phi_theta(s)`` are ``[D]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import linen as nn

ACTIVATIONS = {"tanh": jnp.tanh, "relu": nn.relu}


class Torso(nn.Module):
    """``phi_theta(s)``: ``[..., obs] -> [..., D]``."""

    hidden: int
    features: int
    activation: str

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = nn.relu(nn.Dense(self.hidden, name="hidden")(obs))
        return ACTIVATIONS[self.activation](nn.Dense(self.features, name="features")(x))


class QNetwork(nn.Module):
    """DQN: the torso and a linear head, ``[..., obs] -> [..., A]``."""

    hidden: int
    features: int
    activation: str
    num_actions: int

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        phi = Torso(self.hidden, self.features, self.activation, name="torso")(obs)
        return nn.Dense(self.num_actions, name="head")(phi)


def _scaled_noise(key: jax.Array, size: int) -> jax.Array:
    """``f(x) = sign(x) sqrt(|x|)`` of standard normals (Fortunato et al., 2018, eq 10)."""
    x = jax.random.normal(key, (size,))
    return jnp.sign(x) * jnp.sqrt(jnp.abs(x))


class NoisyDense(nn.Module):
    """A factorised Gaussian noisy linear layer; ``noise_key=None`` gives the mean layer."""

    features: int
    sigma_0: float = 0.5

    @nn.compact
    def __call__(self, x: jax.Array, noise_key: jax.Array | None) -> jax.Array:
        fan_in = x.shape[-1]
        bound = 1 / jnp.sqrt(fan_in)
        uniform = nn.initializers.uniform(scale=2 * bound)
        mu_init = lambda key, shape: uniform(key, shape) - bound  # noqa: E731
        sigma_init = nn.initializers.constant(self.sigma_0 / jnp.sqrt(fan_in))
        mu_w = self.param("mu_w", mu_init, (fan_in, self.features))
        mu_b = self.param("mu_b", mu_init, (self.features,))
        sigma_w = self.param("sigma_w", sigma_init, (fan_in, self.features))
        sigma_b = self.param("sigma_b", sigma_init, (self.features,))
        if noise_key is None:
            return x @ mu_w + mu_b
        key_in, key_out = jax.random.split(noise_key)
        eps_in = _scaled_noise(key_in, fan_in)
        eps_out = _scaled_noise(key_out, self.features)
        weight = mu_w + sigma_w * jnp.outer(eps_in, eps_out)
        return x @ weight + mu_b + sigma_b * eps_out


class NoisyQNetwork(nn.Module):
    """NoisyNet-DQN: every layer of the same MLP is a factorised noisy layer."""

    hidden: int
    features: int
    activation: str
    num_actions: int
    sigma_0: float = 0.5

    @nn.compact
    def __call__(self, obs: jax.Array, noise_key: jax.Array | None = None) -> jax.Array:
        keys = [None] * 3 if noise_key is None else list(jax.random.split(noise_key, 3))
        x = nn.relu(NoisyDense(self.hidden, self.sigma_0, name="hidden")(obs, keys[0]))
        x = NoisyDense(self.features, self.sigma_0, name="features")(x, keys[1])
        x = ACTIVATIONS[self.activation](x)
        return NoisyDense(self.num_actions, self.sigma_0, name="head")(x, keys[2])
