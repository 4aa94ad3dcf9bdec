"""Environments: gymnax ids, the paper's short names, and probe environments.

The probe environments have Q-values known in closed form, for tests of the learners
(as in rejax and bsuite): ``Probe-OneStep`` (one step, reward 1, so ``Q = 1``) and
``Probe-TwoStep`` (reward 0 then 1, so ``Q(s0) = gamma`` and ``Q(s1) = 1``).
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Any

import gymnax
import jax
import jax.numpy as jnp
from flax import struct
from gymnax.environments import environment, spaces

from ipblr_jax.options import build_group, check_bool, check_int, group_dict

# The paper's names (Section 6.1) and its episode limits.
ALIASES = {
    "CartPole": "CartPole-v1",
    "MountainCar": "MountainCar-v0",
    "Acrobot": "Acrobot-v1",
    "DeepSea": "DeepSea-bsuite",
}
# Envs built with a size (gymnax's ``make(env_id, size=N)``), and the sizes allowed.
SIZED = {"DeepSea-bsuite": range(2, 101)}
# Envs whose action mapping is drawn (``DeepSeaOptions.mapping``) and whose observations
# are one-hot rows of a grid, stored as the cell's index (``one_hot_width``).
MAPPED = ("DeepSea-bsuite",)
PAPER_MAX_STEPS = {"CartPole-v1": 1000, "MountainCar-v0": 1000, "Acrobot-v1": 500}


@struct.dataclass
class ProbeState(environment.EnvState):
    position: jax.Array


@struct.dataclass
class ProbeParams(environment.EnvParams):
    max_steps_in_episode: int = 10


class _Probe(environment.Environment[ProbeState, ProbeParams]):
    """A chain of ``length`` states.

    Reward 1 on leaving the last one, which terminates.
    """

    length = 1

    @property
    def default_params(self) -> ProbeParams:
        return ProbeParams()

    @property
    def name(self) -> str:
        return f"Probe-{'OneStep' if self.length == 1 else 'TwoStep'}"

    @property
    def num_actions(self) -> int:
        return 2

    def _obs(self, position: jax.Array) -> jax.Array:
        return jax.nn.one_hot(position, self.length, dtype=jnp.float32)

    def step_env(self, key, state, action, params):
        del key, action
        terminated = state.position == self.length - 1
        reward = terminated.astype(jnp.float32)
        position = jnp.minimum(state.position + 1, self.length - 1)
        state = ProbeState(time=state.time + 1, position=position)
        return self._obs(position), state, reward, terminated, {}

    def reset_env(self, key, params):
        del key
        state = ProbeState(time=0, position=jnp.int32(0))
        return self._obs(state.position), state

    def is_terminated(self, state, params):
        return jnp.asarray(False)

    def action_space(self, params=None):
        return spaces.Discrete(2)

    def observation_space(self, params):
        return spaces.Box(0.0, 1.0, (self.length,), jnp.float32)


class ProbeOneStep(_Probe):
    length = 1


class ProbeTwoStep(_Probe):
    length = 2


PROBES = {"Probe-OneStep": ProbeOneStep, "Probe-TwoStep": ProbeTwoStep}


def known_env_ids() -> list[str]:
    return sorted(set(gymnax.registered_envs) | set(PROBES) | set(ALIASES))


def resolve_env_id(name: str) -> str:
    """The gymnax id for a short name or id; ``ValueError`` naming the allowed ones."""
    env_id = ALIASES.get(name, name)
    if env_id in PROBES or env_id in gymnax.registered_envs:
        return env_id
    close = difflib.get_close_matches(name, known_env_ids(), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(
        f"unknown env {name!r}{hint}; allowed: CartPole, MountainCar, Acrobot "
        "or a gymnax id with discrete actions: "
        f"{', '.join(sorted(gymnax.registered_envs))}"
    )


def make_env(
    env_id: str, max_steps_in_episode: int | None = None, size: int | None = None
) -> tuple[Any, Any]:
    """The environment and its params with the episode limit set (``None``: the env's
    own); ``size`` for the envs in ``SIZED`` (``None``: the env's own). Checks that the
    actions are discrete."""
    if env_id in PROBES:
        env = PROBES[env_id]()
        params = env.default_params
    elif env_id in SIZED and size is not None:
        env, params = gymnax.make(env_id, size=size)
    else:
        env, params = gymnax.make(env_id)
    if max_steps_in_episode is not None:
        params = params.replace(max_steps_in_episode=max_steps_in_episode)
    if not isinstance(env.action_space(params), spaces.Discrete):
        raise ValueError(
            f"env {env_id!r} has continuous actions; the agents here need discrete "
            "actions (e.g. CartPole-v1, MountainCar-v0, Acrobot-v1)"
        )
    return env, params


@dataclasses.dataclass(frozen=True)
class NoEnvOptions:
    """The options of an env that has none of its own."""


@dataclasses.dataclass(frozen=True)
class DeepSeaOptions:
    """DeepSea's own options (bsuite's ``deep_sea``).

    Attributes:
        size: N, an N x N grid and N steps per episode, in [2, 100]; null: the env's
            own (gymnax: 8).
        mapping: the action mapping (which action means "right" in each cell): seed
            (drawn from each point's seed key, fixed for its run, in training and
            evaluation: bsuite's mapping per run) or shared (gymnax's one mapping from
            key(0), for every seed and run).
        stochastic: bsuite's ``deep_sea_stochastic`` (gymnax's ``deterministic=False``):
            "right" fails with probability 1 / N (the column stays), and the treasure
            and the bottom-left cell's rewards get standard normal noise; false: the
            deterministic env. Written to a config only when true, so the
            deterministic env's config reads as it did before the option.
    """

    size: int | None = None
    mapping: str = "seed"
    stochastic: bool = False

    def __post_init__(self) -> None:
        allowed = SIZED["DeepSea-bsuite"]
        size = self.size
        if size is not None and (
            isinstance(size, bool) or not isinstance(size, int) or size not in allowed
        ):
            raise ValueError(
                f"size of DeepSea-bsuite must be an integer in [{allowed.start}, "
                f"{allowed.stop - 1}], got {size!r}"
            )
        if self.mapping not in MAPPINGS:
            raise ValueError(
                f"mapping must be one of {', '.join(MAPPINGS)}, got {self.mapping!r}"
            )
        check_bool("stochastic", self.stochastic)


MAPPINGS = ("seed", "shared")
ENV_OPTIONS = {"DeepSea-bsuite": DeepSeaOptions}


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The environment: its id, its episode limit and its own options.

    Make one with :func:`env_config`, which resolves the defaults that
    depend on the env (its episode limit, its options' defaults) once.

    Attributes:
        env_id: gymnax id (or a probe env's id).
        max_steps_in_episode: episode time limit (truncation, bootstrapped through).
        options: the env's own options (``envs.DeepSeaOptions`` for DeepSea,
            ``envs.NoEnvOptions`` for the others).
    """

    env_id: str
    max_steps_in_episode: int
    options: Any = dataclasses.field(default_factory=lambda: NoEnvOptions())

    def __post_init__(self) -> None:
        check_int("max_steps_in_episode", self.max_steps_in_episode, 1)
        want = options_class(self.env_id)
        if type(self.options) is not want:
            raise ValueError(
                f"env {self.env_id} takes {want.__name__}, got "
                f"{type(self.options).__name__}"
            )

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "max_steps_in_episode": self.max_steps_in_episode,
            "options": {
                name: value
                for name, value in group_dict(self.options).items()
                if not (name == "stochastic" and value is False)
            },
        }


def options_class(env_id: str) -> type:
    """The class of ``env_id``'s own options (``NoEnvOptions`` where it has none)."""
    return ENV_OPTIONS.get(env_id, NoEnvOptions)


def env_config(env_id: str, max_steps_in_episode: int | None = None, **options):
    """The resolved :class:`ipblr_jax.config.EnvConfig` of an env name or id: the
    defaults that depend on the env set once, here, from the env itself (the paper's
    episode limit where it gives one, else the env's own; DeepSea's own size).

    ``options`` are the env's own (DeepSea: ``size``, ``mapping``); one that the env
    does not have is a ``ValueError`` naming it.
    """
    env_id = resolve_env_id(env_id)
    group = build_group(options_class(env_id), f"env {env_id}", options)
    size = getattr(group, "size", None)
    env, params = make_env(env_id, size=size)
    if isinstance(group, DeepSeaOptions) and size is None:
        group = dataclasses.replace(group, size=int(env.size))
    if max_steps_in_episode is None:
        max_steps_in_episode = PAPER_MAX_STEPS.get(
            env_id, int(params.max_steps_in_episode)
        )
    return EnvConfig(env_id, max_steps_in_episode, group)


def one_hot_width(env) -> int | None:
    """The width ``W`` of an env's one-hot observations (DeepSea: ``N * N`` cells),
    which the program stores as an int32 index in ``[0, W]`` (``W``: the all-zeros
    observation after the last row); ``None`` for every other env. ``env``: an
    :class:`ipblr_jax.config.EnvConfig`."""
    if env.env_id not in MAPPED:
        return None
    return env.options.size**2
