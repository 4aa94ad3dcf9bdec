"""Microbenchmark: one BLR update (Algorithm 2) against one bare Gram + eigh.

``python -m experiments.tools.bench_blr seeds=5 repeats=20`` times ``beta_fixed_point``
(``num_iters`` iterations, ``rule="paper"``) in the per-action layout,
``phi [A, M, D]`` with masks from random actions, vmapped over seeds, next to the
floor of its cost: the ``A`` Gram matrices ``Phi^T Phi`` of the same ``[M, D]``
features and their ``eigh``, also vmapped over the seeds. Both are jitted;
compilation is excluded (warm-up calls, ``block_until_ready``, median of the repeats).
The target is a ratio of at most 1.3: the iterations should cost O(M D) each. The refit
does not form the posterior covariance ``V diag(s^2) V^T``; the "with cov" row adds
``posterior_covariance``, one more ``D^3`` product per action, for comparison. The
last line printed is JSON with every number.
"""

from __future__ import annotations

import dataclasses
import json
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from experiments.command import args
from ipblr_jax import IsotropicPrior, beta_fixed_point, posterior_covariance

TARGET_RATIO = 1.3


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """The microbenchmark's sizes.

    Attributes:
        seeds: vmapped seeds (>= 1).
        actions: A, regressions per seed (>= 1).
        features: D, the feature dim (>= 1).
        rows: M, the training rows (>= 1).
        iters: Algorithm 2 iterations (>= 0).
        repeats: timed calls of each function (>= 1).
        warmup: untimed calls first (>= 1).
    """

    seeds: int = 5
    actions: int = 2
    features: int = 256
    rows: int = 1000
    iters: int = 20
    repeats: int = 20
    warmup: int = 3


KEYS = {key.name: key for key in args.keys_of(BenchConfig, args.RUN)}


def parse_args(argv: list[str]) -> dict[str, int]:
    """``key=value`` words over :class:`BenchConfig`; ``ValueError`` on bad input."""
    config = dataclasses.asdict(BenchConfig(**args.parse_words(argv, KEYS)))
    for key, number in config.items():
        low = 0 if key == "iters" else 1
        if number < low:
            raise ValueError(f"{key} must be >= {low}, got {number}")
    return config


def make_inputs(config: dict[str, int]):
    """Per seed: features ``[A, M, D]`` (one network's features seen by every action),
    TD-like targets ``[A, M]``, prior means ``[A, D]`` and action masks ``[A, M]``."""
    seeds = config["seeds"]
    actions = config["actions"]
    rows = config["rows"]
    features = config["features"]
    rng = np.random.default_rng(0)
    phi = np.tanh(rng.normal(size=(seeds, 1, rows, features)))
    phi = np.broadcast_to(phi, (seeds, actions, rows, features))
    y = rng.normal(size=(seeds, 1, rows)).repeat(actions, axis=1)
    taken = rng.integers(0, actions, size=(seeds, 1, rows))
    mask = taken == np.arange(actions)[None, :, None]
    prior_mean = 0.1 * rng.normal(size=(seeds, actions, features))
    return [jnp.asarray(a, jnp.float32) for a in (phi, y, prior_mean, mask)]


def blr_call(num_iters: int, outputs: str = "all"):
    def one(phi, y, prior_mean, mask):
        prior = IsotropicPrior(prior_mean, 1.0)
        beta, posterior, history = beta_fixed_point(
            phi, y, prior, 1.0, mask=mask, num_iters=num_iters, rule="paper"
        )
        if outputs == "beta":  # everything else is dead code to XLA
            return beta
        if outputs == "with_cov":
            return beta, posterior, posterior_covariance(posterior), history
        return beta, posterior, history

    return jax.jit(jax.vmap(one))


def gram_eigh_call():
    def one(phi):
        gram = jnp.einsum("and,ane->ade", phi, phi, precision=jax.lax.Precision.HIGHEST)
        return jnp.linalg.eigh(gram)

    return jax.jit(jax.vmap(one))


def time_calls(calls: dict, repeats: int, warmup: int) -> dict[str, list[float]]:
    """Seconds per call for each function, compile excluded.

    The calls take turns within every repeat, so that a change in the load of a shared
    machine hits all of them alike instead of biasing their ratio.
    """
    for fn, call_args in calls.values():
        for _ in range(warmup):
            jax.block_until_ready(fn(*call_args))
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, (fn, call_args) in calls.items():
            start = time.perf_counter()
            jax.block_until_ready(fn(*call_args))
            times[name].append(time.perf_counter() - start)
    return times


LABELS = {
    "blr": "beta_fixed_point",
    "blr_with_cov": "  same, with the covariance",
    "blr_beta_only": "  same, only beta returned",
    "blr_0_iters": "  same, num_iters=0",
    "gram_eigh": "bare Gram + eigh",
}


def main(argv: list[str]) -> int:
    try:
        config = parse_args(argv)
    except args.HelpRequested:
        print(args.help_text("experiments.tools.bench_blr", KEYS, intro=__doc__))
        return 0
    except ValueError as error:
        print(f"bench_blr: {error}", file=sys.stderr)
        return 2
    data = make_inputs(config)
    iters = config["iters"]
    calls = {
        "blr": (blr_call(iters), data),
        "blr_with_cov": (blr_call(iters, "with_cov"), data),
        "blr_beta_only": (blr_call(iters, "beta"), data),
        "blr_0_iters": (blr_call(0), data),
        "gram_eigh": (gram_eigh_call(), data[:1]),
    }
    times = time_calls(calls, config["repeats"], config["warmup"])
    medians = {name: 1e6 * statistics.median(t) for name, t in times.items()}
    minima = {name: 1e6 * min(t) for name, t in times.items()}
    ratio = medians["blr"] / medians["gram_eigh"]
    device = jax.devices()[0]
    print(
        f"bench_blr: A={config['actions']} D={config['features']} M={config['rows']} "
        f"vmapped over seeds={config['seeds']}, num_iters={iters}, rule=paper; "
        f"{config['repeats']} repeats; jax {jax.__version__} on {device.platform} "
        f"({device.device_kind}, {jax.device_count()} device(s))"
    )
    print(f"{'':<28} {'median us/call':>15} {'min us/call':>12} {'median / bare':>14}")
    for name, label in LABELS.items():
        print(
            f"{label:<28} {medians[name]:>15.1f} {minima[name]:>12.1f} "
            f"{medians[name] / medians['gram_eigh']:>13.3f}x"
        )
    verdict = "meets" if ratio <= TARGET_RATIO else "MISSES"
    print(f"ratio {ratio:.3f}x, target <= {TARGET_RATIO}x: {verdict} the target")
    result = {
        **config,
        "rule": "paper",
        "platform": device.platform,
        "device_kind": device.device_kind,
        "jax": jax.__version__,
        "median_us_per_call": {k: round(v, 1) for k, v in medians.items()},
        "min_us_per_call": {k: round(v, 1) for k, v in minima.items()},
        "ratio": round(ratio, 4),
        "target_ratio": TARGET_RATIO,
        "meets_target": ratio <= TARGET_RATIO,
    }
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
