"""The reproduction's statistics: comparisons of two series over seeds, and the
cross-env normalised aggregate.

A comparison of two series is rliable's probability of improvement ``P(X > Y)`` over
seeds with a 95% stratified-bootstrap CI (:func:`experiments.command.report.compare`):
``better`` when the CI lies above 0.5, ``worse`` when below, else ``tie``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from experiments.command import folder, records
from experiments.command.keys import flat_static
from experiments.command.report import compare, seeded_numpy
from experiments.figures.parts import seed_folders
from experiments.paper import settings
from experiments.paper.series import LOWER_IS_BETTER, Data

FIRST_SEEDS = 5  # the paper's seed count: what 5 seeds alone would have said
REPS = 2000  # bootstrap resamples of every interval (the tests lower it)
RANDOM_EPISODES = 1000


def comparisons(
    data: Mapping[str, Data],
    pairs: Sequence[tuple[str, str]],
    measure: str,
    seeds: int | None = None,
) -> list[dict]:
    """One comparison per available pair ``(x, y)`` of series keys, on ``measure``."""
    rows = []
    for x, y in pairs:
        if x not in data or y not in data:
            continue
        a = data[x].measure(measure)[:seeds]
        b = data[y].measure(measure)[:seeds]
        result = compare(a, b, measure in LOWER_IS_BETTER, reps=REPS)
        rows.append({"x": x, "y": y, "measure": measure, **result})
    return rows


def spread_difference(tanh: Sequence[np.ndarray], relu: Sequence[np.ndarray]):
    """Spread (max - min over dims of the mean final_return) of tanh minus relu's,
    with a 95% bootstrap CI (seeds resampled within each configuration)."""
    rng = np.random.default_rng(0)

    def spread(groups, resample):
        means = []
        for g in groups:
            if resample:
                g = g[rng.integers(0, len(g), len(g))]
            means.append(g.mean())
        return max(means) - min(means)

    point = spread(tanh, False) - spread(relu, False)
    boot = [spread(tanh, True) - spread(relu, True) for _ in range(REPS)]
    ci = [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))]
    return float(point), ci


def normalised_aggregate(
    scores: Mapping[str, np.ndarray], normalisers: Mapping[str, tuple[float, float]]
) -> dict:
    """Mean and IQM over envs x seeds of min-max normalised scores, 95% CIs
    (stratified over envs); ``scores[env]`` is ``[S]``, seeds matched by count."""
    from rliable import library, metrics

    envs = [env for env in scores if env in normalisers]
    seeds = min(len(scores[env]) for env in envs)
    columns = []
    for env in envs:
        low, high = normalisers[env]
        columns.append((scores[env][:seeds] - low) / (high - low))
    table = np.stack(columns, axis=1)  # [S, envs]

    def both(x):
        return np.array([metrics.aggregate_mean(x), metrics.aggregate_iqm(x)])

    with warnings.catch_warnings(), seeded_numpy():
        warnings.simplefilter("ignore", FutureWarning)
        points, cis = library.get_interval_estimates(
            {"x": table}, both, reps=REPS, random_state=np.random.RandomState(0)
        )
    point = points["x"]  # [mean, IQM]
    low, high = cis["x"]  # [mean, IQM] each
    return {
        "envs": envs,
        "mean": float(point[0]),
        "mean_ci": [float(low[0]), float(high[0])],
        "iqm": float(point[1]),
        "iqm_ci": [float(low[1]), float(high[1])],
    }


def random_policy_return(
    env_id: str, max_steps: int, episodes=RANDOM_EPISODES
) -> float:
    """Mean return of the uniform random policy (fixed key), on device."""
    import jax
    import jax.numpy as jnp

    from ipblr_jax.envs import make_env

    env, params = make_env(env_id, max_steps)
    actions = env.action_space(params).n

    def episode(key):
        key, reset = jax.random.split(key)
        _, state = env.reset(reset, params)

        def body(carry, _):
            key, state, total, running = carry
            key, k_act, k_step = jax.random.split(key, 3)
            action = jax.random.randint(k_act, (), 0, actions)
            _, state, reward, terminated, truncated, _ = env.step(
                k_step, state, action, params
            )
            total = total + jnp.where(running, reward, 0.0)
            running = running & ~(terminated | truncated)
            return (key, state, total, running), None

        init = (key, state, jnp.zeros(()), jnp.ones((), bool))
        (_, _, total, _), _ = jax.lax.scan(body, init, length=max_steps)
        return total

    keys = jax.random.split(jax.random.key(20240), episodes)
    return float(jax.jit(jax.vmap(episode))(keys).mean())


def env_maximum(env_id: str, max_steps: int) -> float:
    """The largest return the env allows: CartPole +1 per step up to its limit;
    MountainCar and Acrobot cost 1 per step, so 0 bounds them."""
    return float(max_steps) if env_id.startswith("CartPole") else 0.0


def normalisers(root: Path, data) -> dict[str, tuple[float, float]]:
    """Per env with a finished ipblr run: the random policy's and the best return."""
    out = {}
    for env in settings.ENVS:
        d = data.get(f"{env}/ipblr")
        if d is None:
            continue
        first = seed_folders(root / "fig2" / f"{env}-ipblr")[0]  # its first part
        config = records.read_json(first / folder.CONFIG)
        static = flat_static(config["runs"][0]["static"])
        limit = static["max_steps_in_episode"]
        out[env] = (
            random_policy_return(static["env_id"], limit),
            env_maximum(static["env_id"], limit),
        )
    return out
