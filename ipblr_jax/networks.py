"""Flax networks: the shared torso, the DQN head and the factorised NoisyNet.

Every agent uses the same MLP shape (paper Section 6.3): hidden layer 50 (ReLU), feature
layer ``D`` with a configurable last activation (``tanh`` or ``relu``), so that the BLR
agents' features ``phi_theta(s)`` are ``[D]``.

One-hot observations (DeepSea's grid, ``W = N * N`` cells) may come as the int32 cell
index ``[...]`` instead of the float row ``[..., W]``: with ``one_hot_width = W`` set,
the first layer is then the kernel's row ``kernel[index] + bias``, exactly the one-hot
matmul ``one_hot(index) @ kernel + bias`` (a sum with one nonzero product), at a cost
that does not grow with ``W``; a float row still takes the matmul, with the same params.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import linen as nn

ACTIVATIONS = {"tanh": jnp.tanh, "relu": nn.relu}


def is_index(obs: jax.Array) -> bool:
    """Whether ``obs`` is one-hot observations given by their index (an int dtype)."""
    return jnp.issubdtype(obs.dtype, jnp.integer)


def obs_batch_shape(obs: jax.Array) -> tuple[int, ...]:
    """The batch shape ``[...]`` of observations ``[..., obs]`` or indices ``[...]``."""
    return tuple(obs.shape) if is_index(obs) else tuple(obs.shape[:-1])


def lookup_rows(matrix: jax.Array, index: jax.Array) -> jax.Array:
    """``one_hot(index, W) @ matrix`` as a row lookup: ``[..., F]`` from ``[W, F]`` and
    ``index [...]`` (int); ``index == W``, the all-zeros observation, gives zeros."""
    return jnp.take(matrix, index, axis=0, mode="fill", fill_value=0)


class OneHotDense(nn.Module):
    """``nn.Dense`` (same params, names and init) for one-hot inputs of width ``W``:
    the float row ``[..., W]`` by the matmul, the index ``[...]`` by a row lookup."""

    features: int
    one_hot_width: int

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        shape = (self.one_hot_width, self.features)
        kernel = self.param("kernel", nn.initializers.lecun_normal(), shape)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        if is_index(x):
            return lookup_rows(kernel, x) + bias
        return x @ kernel + bias


def input_layer(hidden: int, one_hot_width: int | None) -> nn.Module:
    """The first layer, named ``hidden``: ``nn.Dense(hidden)``, or
    :class:`OneHotDense` on the cell indices of a one-hot env (``one_hot_width``).
    Call it inside a compact module's ``__call__``."""
    if one_hot_width is None:
        return nn.Dense(hidden, name="hidden")
    return OneHotDense(hidden, one_hot_width, name="hidden")


class Torso(nn.Module):
    """``phi_theta(s)``: ``[..., obs] -> [..., D]``, or ``[...] -> [..., D]`` from
    indices when ``one_hot_width`` is set."""

    hidden: int
    features: int
    activation: str
    one_hot_width: int | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        x = nn.relu(input_layer(self.hidden, self.one_hot_width)(obs))
        return ACTIVATIONS[self.activation](nn.Dense(self.features, name="features")(x))


class QNetwork(nn.Module):
    """DQN: the torso and a linear head, ``[..., obs] -> [..., A]`` (or ``[...]``
    indices, with ``one_hot_width``)."""

    hidden: int
    features: int
    activation: str
    num_actions: int
    one_hot_width: int | None = None

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        width = (self.hidden, self.features, self.activation, self.one_hot_width)
        phi = Torso(*width, name="torso")(obs)
        return nn.Dense(self.num_actions, name="head")(phi)


def _scaled_noise(key: jax.Array, size: int) -> jax.Array:
    """``f(x) = sign(x) sqrt(|x|)`` of standard normals.

    Fortunato et al. (2018), eq 10.
    """
    x = jax.random.normal(key, (size,))
    return jnp.sign(x) * jnp.sqrt(jnp.abs(x))


class NoisyDense(nn.Module):
    """A factorised Gaussian noisy linear layer.

    ``noise_key=None`` gives the mean layer. With ``one_hot_width`` set, an index
    input ``[...]`` takes the rows of the noisy weight,
    ``mu_w[i] + sigma_w[i] * eps_in[i] eps_out``, built for those rows only.
    """

    features: int
    sigma_0: float = 0.5
    one_hot_width: int | None = None

    @nn.compact
    def __call__(self, x: jax.Array, noise_key: jax.Array | None) -> jax.Array:
        index = self.one_hot_width is not None and is_index(x)
        fan_in = self.one_hot_width if index else x.shape[-1]
        bound = 1 / jnp.sqrt(fan_in)
        uniform = nn.initializers.uniform(scale=2 * bound)
        mu_init = lambda key, shape: uniform(key, shape) - bound  # noqa: E731
        sigma_init = nn.initializers.constant(self.sigma_0 / jnp.sqrt(fan_in))
        mu_w = self.param("mu_w", mu_init, (fan_in, self.features))
        mu_b = self.param("mu_b", mu_init, (self.features,))
        sigma_w = self.param("sigma_w", sigma_init, (fan_in, self.features))
        sigma_b = self.param("sigma_b", sigma_init, (self.features,))
        if noise_key is None:
            return (lookup_rows(mu_w, x) if index else x @ mu_w) + mu_b
        key_in, key_out = jax.random.split(noise_key)
        eps_in = _scaled_noise(key_in, fan_in)
        eps_out = _scaled_noise(key_out, self.features)
        if index:  # the same products as the full weight's, on the looked-up rows
            outer = lookup_rows(eps_in, x)[..., None] * eps_out
            rows = lookup_rows(mu_w, x) + lookup_rows(sigma_w, x) * outer
            return rows + mu_b + sigma_b * eps_out
        weight = mu_w + sigma_w * jnp.outer(eps_in, eps_out)
        return x @ weight + mu_b + sigma_b * eps_out


class NoisyQNetwork(nn.Module):
    """NoisyNet-DQN: every layer of the same MLP is a factorised noisy layer."""

    hidden: int
    features: int
    activation: str
    num_actions: int
    sigma_0: float = 0.5
    one_hot_width: int | None = None

    @nn.compact
    def __call__(self, obs: jax.Array, noise_key: jax.Array | None = None) -> jax.Array:
        keys = [None] * 3 if noise_key is None else list(jax.random.split(noise_key, 3))
        first = NoisyDense(self.hidden, self.sigma_0, self.one_hot_width, name="hidden")
        x = nn.relu(first(obs, keys[0]))
        x = NoisyDense(self.features, self.sigma_0, name="features")(x, keys[1])
        x = ACTIVATIONS[self.activation](x)
        return NoisyDense(self.num_actions, self.sigma_0, name="head")(x, keys[2])
