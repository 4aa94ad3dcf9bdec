"""Throughput benchmark: env steps/s of the training program, compile excluded.

    python -m experiments.bench env=CartPole agent=ipblr seeds=5 steps=20000
    python -m experiments.bench env=CartPole agent=all seeds=5 steps=20000 floor=true

Prints one line per agent (env steps/s summed over seeds, compile seconds, peak memory)
and, with ``floor=true``, the bare gradient step of that agent's network, loss and batch
with no env and no buffer, vmapped over the same seeds, on one device and on all
devices. The last line is JSON.
"""

from __future__ import annotations

import os

if "XLA_FLAGS" not in os.environ:  # each CPU core a device, unless the user says else
    os.environ["XLA_FLAGS"] = f"--xla_force_host_platform_device_count={os.cpu_count()}"

import json
import resource
import sys
import time

from experiments import cli


def _peak_memory_mb() -> float:
    import jax

    stats = jax.local_devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:  # accelerators report their own
        return stats["peak_bytes_in_use"] / 2**20
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # host, kB -> MB


def time_run(plan) -> dict:
    from ipblr_jax.runner import Run

    run = Run(plan.spec)
    run.start()
    while not run.finished:
        run.run_chunk()
    total = run.steps_done * run.num_points
    return {
        "steps_per_s": total / run.run_s,
        "compile_s": run.compile_s,
        "run_s": run.run_s,
        "env_steps": total,
    }


def time_floor(static, num_seeds: int, steps: int) -> dict:
    """The bare per-step gradient step, one scan of ``steps``, on 1 and on all devices."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from ipblr_jax import agents
    from ipblr_jax.config import HParams
    from ipblr_jax.train import Env

    env = Env.make(static)
    module = agents.network(static, env.num_actions)
    hp = HParams().as_arrays()

    def one_seed(key):
        key_init, key_data = jax.random.split(key)
        params = module.init(key_init, jnp.zeros((env.obs_dim,)))
        tx = agents.optimizer(hp.lr)
        posterior = agents.initial_posterior(static, env.num_actions, hp.sigma)
        posterior = posterior._replace(mean=posterior.mean + 0.1)
        pool = jax.random.normal(key_data, (1024, env.obs_dim))

        def step(carry, key):
            params, opt_state = carry
            index = jax.random.randint(key, (static.batch_size,), 0, 1024)
            batch = agents.Batch(
                pool[index],
                index % env.num_actions,
                jnp.ones(static.batch_size),
                pool[(index + 1) % 1024],
                jnp.zeros(static.batch_size, bool),
            )
            grads = jax.grad(agents.td_loss, argnums=2)(
                static, module, params, params, posterior, hp, batch, key
            )
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), None

        carry = (params, tx.init(params))
        carry, _ = jax.lax.scan(step, carry, jax.random.split(key, steps))
        return carry[0]

    results = {}
    for label, devices in (
        ("one_device", jax.local_devices()[:1]),
        ("all_devices", jax.local_devices()),
    ):
        padded = -(-num_seeds // len(devices)) * len(devices)
        sharding = NamedSharding(
            Mesh(np.asarray(devices), ("points",)), PartitionSpec("points")
        )
        keys = jax.device_put(jax.random.split(jax.random.key(0), padded), sharding)
        fn = jax.jit(jax.vmap(one_seed))
        start = time.perf_counter()
        compiled = fn.lower(keys).compile()
        compile_s = time.perf_counter() - start
        start = time.perf_counter()
        jax.block_until_ready(compiled(keys))
        run_s = time.perf_counter() - start
        results[label] = {
            "steps_per_s": num_seeds
            * steps
            / run_s,  # the padded seeds are not counted
            "devices": len(devices),
            "compile_s": compile_s,
        }
    return results


def main(argv: list[str]) -> int:
    args = dict(a.split("=", 1) for a in argv if "=" in a)
    floor = args.pop("floor", "false").lower() == "true"
    agent = args.pop("agent", "ipblr")
    names = ("ipblr", "bdqn", "noisynet", "dqn") if agent == "all" else (agent,)
    args.setdefault("steps", "20000")
    args.setdefault("episodes", "0")
    import jax

    report = {
        "device": str(jax.local_devices()[0].platform),
        "devices": jax.local_device_count(),
    }
    for name in names:
        try:
            plan = cli.plan_benchmark(
                [f"{k}={v}" for k, v in args.items()] + [f"agent={name}"]
            )
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return 2
        result = time_run(plan)
        result["peak_memory_mb"] = _peak_memory_mb()
        report[name] = result
        print(
            f"{name:9s} {result['steps_per_s']:9.0f} env steps/s (summed over "
            f"{plan.spec.seeds} seeds)   compile {result['compile_s']:5.1f} s   "
            f"peak memory {result['peak_memory_mb']:.0f} MB",
            flush=True,
        )
        if floor:
            # The same network, loss and batch as this agent, with no env and no buffer.
            result["floor"] = time_floor(
                plan.spec.static, plan.spec.seeds, plan.spec.total_steps
            )
            result["vs_floor"] = (
                result["steps_per_s"] / result["floor"]["all_devices"]["steps_per_s"]
            )
            for label, timing in result["floor"].items():
                print(
                    f"  floor {label:11s} {timing['steps_per_s']:9.0f} grad steps/s "
                    f"({timing['devices']} device(s)); agent at {result['steps_per_s'] / timing['steps_per_s']:.2f}x",
                    flush=True,
                )
    if "ipblr" in report and "dqn" in report:
        report["ipblr_vs_dqn"] = (
            report["ipblr"]["steps_per_s"] / report["dqn"]["steps_per_s"]
        )
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
