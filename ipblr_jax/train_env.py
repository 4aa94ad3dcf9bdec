"""The environment as the training program runs it, for one point.

* Observations as the program holds them (in its state and replay buffer): the
  flattened float row ``[obs_dim]``, or, on one-hot envs (DeepSea, ``W = N * N``), the
  int32 index ``[]`` of the cell in ``[0, W]``, ``W`` standing for the all-zeros
  observation after the last row. The networks' first layer takes either
  (:mod:`ipblr_jax.networks`), with the same result.
* DeepSea's action mapping (``envs.DeepSeaOptions.mapping``): ``shared`` is gymnax's,
  drawn from ``key(0)`` once for every seed and run; ``seed`` draws one from the
  point's seed key at init (bsuite draws one per run) and holds it in the env state.
  gymnax's auto-reset puts its own mapping back at every episode end, so
  :meth:`Env.step` keeps the held one, and evaluation's resets take it from the
  training state.
* Stochastic DeepSea (``envs.DeepSeaOptions.stochastic``, bsuite's
  ``deep_sea_stochastic``): its reward is noisy, so each finished episode also carries
  bsuite's two flags, read from gymnax's running counts (:meth:`Env.episode_flags`):
  *bad* (a "left" taken on the diagonal, the cells from which the treasure can still
  be reached) and *treasure* (the treasure's reward was collected, without the noise).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import chex
import jax
import jax.numpy as jnp
import numpy as np

from ipblr_jax import envs
from ipblr_jax.envs import EnvConfig


@dataclasses.dataclass(frozen=True)
class Env:
    """The gymnax env and its params, with the sizes and options the program needs.

    Attributes:
        env: the gymnax env.
        params: its params (the episode limit set).
        obs_dim: the flattened observation width (the network's input width).
        num_actions: ``A``.
        one_hot_width: ``W`` where observations are held as indices, else None.
        mapping: DeepSea's action mapping, ``seed`` or ``shared``; None elsewhere.
        stochastic: stochastic DeepSea, whose episodes carry bsuite's flags.
    """

    env: Any
    params: Any
    obs_dim: int
    num_actions: int
    one_hot_width: int | None = None
    mapping: str | None = None
    stochastic: bool = False

    @classmethod
    def make(cls, config: EnvConfig) -> Env:
        """The env of a resolved :class:`ipblr_jax.config.EnvConfig`."""
        size = getattr(config.options, "size", None)
        env, params = envs.make_env(config.env_id, config.max_steps_in_episode, size)
        stochastic = bool(getattr(config.options, "stochastic", False))
        if stochastic:
            params = params.replace(deterministic=False)  # deep_sea_stochastic
        obs_shape = env.observation_space(params).shape
        return cls(
            env,
            params,
            int(np.prod(obs_shape)),
            int(env.action_space(params).n),
            envs.one_hot_width(config),
            getattr(config.options, "mapping", None),
            stochastic,
        )

    @property
    def obs_shape(self) -> tuple[int, ...]:
        """One held observation's shape: ``[]`` (an index) or ``[obs_dim]``."""
        return () if self.one_hot_width is not None else (self.obs_dim,)

    @property
    def obs_dtype(self) -> jnp.dtype:
        return jnp.dtype(jnp.int32 if self.one_hot_width is not None else jnp.float32)

    def encode(self, obs: jax.Array) -> jax.Array:
        """A gymnax observation as held: ``[obs_dim]`` float32, or the int32 index
        ``[]`` of its one nonzero entry (``W`` if it has none)."""
        flat = jnp.reshape(obs, (-1,)).astype(jnp.float32)
        if self.one_hot_width is None:
            return flat
        chex.assert_shape(flat, (self.one_hot_width,))
        index = jnp.argmax(flat).astype(jnp.int32)
        return jnp.where(flat[index] > 0, index, jnp.int32(self.one_hot_width))

    def draw_mapping(self, key: jax.Array) -> jax.Array:
        """A DeepSea action mapping ``[N, N]`` int32 (the action that moves right in
        each cell), drawn as gymnax draws its own: Bernoulli(1/2) per cell."""
        size = self.env.size
        return jax.random.bernoulli(key, 0.5, (size, size)).astype(jnp.int32)

    def start(self, key: jax.Array, key_mapping: jax.Array | None) -> tuple[Any, Any]:
        """The first ``(obs, state)`` of a point: ``key`` resets the env and, under
        ``mapping=seed``, ``key_mapping`` draws the mapping it holds for the run."""
        obs, state = self.env.reset(key, self.params)
        if key_mapping is not None:
            state = state.replace(action_mapping=self.draw_mapping(key_mapping))
        return obs, state

    def reset(self, key: jax.Array, held: Any) -> tuple[Any, Any]:
        """A new episode's ``(obs, state)`` that keeps ``held``'s (a state of this
        point's run) action mapping under ``mapping=seed``."""
        obs, state = self.env.reset(key, self.params)
        return obs, self._keep_mapping(state, held)

    def step(self, key: jax.Array, state: Any, action: jax.Array):
        """gymnax's ``step`` (auto-reset included), with the held mapping kept."""
        obs, next_state, reward, terminated, truncated, info = self.env.step(
            key, state, action, self.params
        )
        next_state = self._keep_mapping(next_state, state)
        return obs, next_state, reward, terminated, truncated, info

    def episode_flags(
        self, state: Any, next_state: Any
    ) -> tuple[jax.Array, jax.Array] | None:
        """bsuite's ``(bad, treasure)`` ``[]`` bool each, for the episode that ends
        at the step from ``state`` to ``next_state`` (meaningful where it ends), on
        stochastic DeepSea; None on every other env.

        gymnax carries its running counts ``total_bad_episodes`` (episodes with a
        "left" on the diagonal) and ``denoised_return`` (treasures collected, without
        noise or move costs) across its auto-reset, so one step's increase is the
        ending episode's flag (the treasure is paid on an episode's last step).
        """
        if not self.stochastic:
            return None
        bad = next_state.total_bad_episodes > state.total_bad_episodes
        treasure = next_state.denoised_return > state.denoised_return
        return bad, treasure

    def _keep_mapping(self, state: Any, held: Any) -> Any:
        if self.mapping != "seed":
            return state  # shared: gymnax's own, already in every state
        return state.replace(action_mapping=held.action_mapping)
