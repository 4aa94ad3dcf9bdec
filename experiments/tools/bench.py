"""Throughput benchmark: env steps/s of the training program, compile excluded.

    python -m experiments.tools.bench env=CartPole agent=ipblr seeds=5 steps=20000
    python -m experiments.tools.bench env=CartPole agent=all seeds=5 floor=true
    python -m experiments.tools.bench env=CartPole agent=ipblr scale=true
    python -m experiments.tools.bench env=CartPole agent=[ipblr,dqn] profile=true
    python -m experiments.tools.bench env=CartPole agent=[dqn,ipblr] seeds=10 deepsea=50

Prints one line per agent (env steps/s summed over seeds, compile seconds, peak memory)
and, with ``floor=true``, the bare gradient step of that agent's network, loss and batch
with no env and no buffer, vmapped over the same seeds, on one device and on all
devices. With ``scale=true``, each agent runs at 1, 2, 5, 10, 20, 50 and 100 points
(seeds) instead, and a table gives steps/s, peak memory, the points per device and the
bytes of one point's training state by part, up to the largest count that the memory
check lets through. With ``profile=true``, XLA's op timings of a few traced chunks are
added up by the source function of each op (:mod:`experiments.tools.profile`). With
``deepsea=N``, each agent then runs again on DeepSea of size N (bsuite's buffer of
10,000), and the JSON gives each DeepSea row's steps/s over the same agent's on the
env, and every row's over dqn's on the same env. The last line is JSON.
"""

from __future__ import annotations

# Before jax is imported: each CPU core a device, unless XLA_FLAGS sets the count.
if __name__ == "__main__":
    import experiments

    experiments.default_host_devices()

import dataclasses  # noqa: E402
import json  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

from experiments.command import args, keys, plan, usage  # noqa: E402
from ipblr_jax.config import AGENTS  # noqa: E402

DEFAULT_STEPS = 20_000  # a benchmark's own budget: long enough to time, short to run
DEEPSEA_BUFFER = 10_000  # bsuite's baseline replay capacity, as the DeepSea study's
SCALE_POINTS = (1, 2, 5, 10, 20, 50, 100)
KEYS = {
    **{
        k: v
        for k, v in keys.KEYS.items()
        if k not in keys.OPTION_KEYS + keys.PROCESS_KEYS
    },
    "floor": args.Key(
        "floor",
        args.RUN,
        bool,
        False,
        "also time each agent's bare gradient step (no env, no buffer), on one "
        "device and on all devices",
    ),
    "scale": args.Key(
        "scale",
        args.RUN,
        bool,
        False,
        f"time each agent at {', '.join(map(str, SCALE_POINTS))} points instead "
        "(seeds is then ignored), with memory and bytes per point",
    ),
    "profile": args.Key(
        "profile",
        args.RUN,
        bool,
        False,
        "instead, trace one BLR block and add up XLA's op times by the source function "
        "of each op",
    ),
    "deepsea": args.Key(
        "deepsea",
        args.RUN,
        int,
        None,
        "also time each agent on DeepSea of this size (buffer_size 10000), with its "
        "steps/s over the same agent's on env",
    ),
}


def parse(argv: list[str]) -> tuple[list[plan.RunPlan], bool, str | None]:
    """One run per agent (``agent=all``: every agent), floor, and the other mode
    (``scale``, ``profile`` or ``None``); ``ValueError`` on bad input."""
    values = args.parse_words(argv, KEYS)
    floor = values.pop("floor", False)
    scale = values.pop("scale", False)
    profile = values.pop("profile", False)
    deepsea = values.pop("deepsea", None)
    if floor + scale + profile > 1:
        raise ValueError("floor, scale and profile are three benchmarks: give one")
    if deepsea is not None and (scale or profile):
        raise ValueError(
            "deepsea adds rows to the plain benchmark: not with scale or profile"
        )
    agents = values.pop("agent", "ipblr")
    agents = AGENTS if agents == "all" else plan.as_tuple(agents)
    for name in keys.STATIC_KEYS:
        if isinstance(values.get(name), tuple) and len(values[name]) > 1:
            raise ValueError(
                f"{name} takes one value in a benchmark (one compiled call), got a list"
            )
    values.setdefault("steps", DEFAULT_STEPS)
    values.setdefault("episodes", 0)
    # One run per agent; a key of some listed agents' applies to those (plan's rule).
    runs = [
        plan.build_runs({**values, "agent": agent}, agents)[1][0] for agent in agents
    ]
    if deepsea is not None:
        sized = {**values, "env": "DeepSea", "size": deepsea}
        sized["buffer_size"] = DEEPSEA_BUFFER
        runs += [
            plan.build_runs({**sized, "agent": agent}, agents)[1][0] for agent in agents
        ]
    return runs, floor, "scale" if scale else "profile" if profile else None


_STATUS, _CLEAR_REFS = Path("/proc/self/status"), Path("/proc/self/clear_refs")


def _reset_peak_memory() -> None:
    """Restarts the host's peak-RSS count (Linux: ``5 > /proc/self/clear_refs``), so
    that each run of a table reports its own peak; elsewhere the peak stays the
    process's. An accelerator's ``peak_bytes_in_use`` cannot be reset."""
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        pass


def _peak_memory_mb() -> float:
    """The device's peak bytes in use where it reports them (accelerators), else the
    host's peak RSS since :func:`_reset_peak_memory` (``VmHWM``; ``ru_maxrss``, the
    whole process's, where ``/proc`` is missing)."""
    import jax

    stats = jax.local_devices()[0].memory_stats() or {}
    if "peak_bytes_in_use" in stats:  # accelerators report their own
        return stats["peak_bytes_in_use"] / 2**20
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024  # kB -> MB
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # host, kB -> MB


def time_floor(static, num_seeds: int, steps: int) -> dict:
    """The bare per-step gradient step, one scan of ``steps``, on 1 and on all
    devices."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import optax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    from ipblr_jax import agents
    from ipblr_jax.config import default_hparams
    from ipblr_jax.train import Setup

    setup = Setup.make(static)
    agent, obs_dim, num_actions = setup.agent, setup.env.obs_dim, setup.env.num_actions
    hp = default_hparams(static.agent).as_arrays()

    def one_seed(key):
        key_init, key_data = jax.random.split(key)
        state = agent.init(key_init, obs_dim, hp)
        if hasattr(state, "posterior"):  # a BLR head: a nonzero mean, so it trains
            posterior = state.posterior._replace(mean=state.posterior.mean + 0.1)
            state = state._replace(posterior=posterior)
        tx = agents.optimizer()
        if setup.env.one_hot_width is None:
            pool = jax.random.normal(key_data, (1024, obs_dim))
        else:  # one-hot observations, held as indices (the all-zeros one included)
            pool = jax.random.randint(key_data, (1024,), 0, obs_dim + 1)

        def step(carry, key):
            params, opt_state = carry
            index = jax.random.randint(key, (static.batch_size,), 0, 1024)
            batch = agents.Batch(
                pool[index],
                index % num_actions,
                jnp.ones(static.batch_size),
                pool[(index + 1) % 1024],
                jnp.zeros(static.batch_size, bool),
            )
            grads = jax.grad(agent.td_loss)(params, state, hp, batch, key)
            updates, opt_state = tx.update(grads, opt_state, params)
            return (optax.apply_updates(params, updates), opt_state), None

        carry = (state.params, agent.init_optimizer(state, hp))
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
            "steps_per_s": num_seeds * steps / run_s,  # padded seeds not counted
            "devices": len(devices),
            "compile_s": compile_s,
        }
    return results


def main(argv: list[str]) -> int:
    try:
        runs, floor, mode = parse(argv)
    except args.HelpRequested:
        print(usage.help_text("experiments.tools.bench", KEYS))
        return 0
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    import jax

    from ipblr_jax.harness import resources
    from ipblr_jax.harness.runner import Run

    report = {
        "device": str(jax.local_devices()[0].platform),
        "device_kind": str(jax.local_devices()[0].device_kind),
        "devices": jax.local_device_count(),
    }
    if mode == "scale":
        report["scale"] = {run.static.agent: scale_table(run.spec) for run in runs}
        print(json.dumps(report))
        return 0
    if mode == "profile":
        from experiments.tools.profile import profile_run

        report["profile"] = {run.static.agent: profile_run(run.spec) for run in runs}
        print(json.dumps(report))
        return 0
    for run in runs:
        name, spec = row_name(run, runs[0]), run.spec
        _reset_peak_memory()
        timed = Run(spec)
        timed.run()
        total = timed.steps_done * timed.num_points
        result = {"steps_per_s": total / timed.run_s, "env_steps": total}
        result.update(compile_s=timed.compile_s, run_s=timed.run_s)
        result["peak_memory_mb"] = _peak_memory_mb()
        estimate = resources.memory_estimate(spec)
        result["state_mb"] = estimate["per_point"]["total"] * spec.num_points / 2**20
        report[name] = result
        print(
            f"{name:9s} {result['steps_per_s']:9.0f} env steps/s (summed over "
            f"{spec.seeds} seeds)   compile {result['compile_s']:5.1f} s   "
            f"peak memory {result['peak_memory_mb']:.0f} MB (training state "
            f"{result['state_mb']:.0f} MB)",
            flush=True,
        )
        if floor:
            # The same network, loss and batch as this agent, with no env and no buffer.
            result["floor"] = time_floor(run.static, spec.seeds, spec.total_steps)
            all_devices = result["floor"]["all_devices"]["steps_per_s"]
            result["vs_floor"] = result["steps_per_s"] / all_devices
            for label, timing in result["floor"].items():
                print(
                    f"  floor {label:11s} {timing['steps_per_s']:9.0f} grad steps/s "
                    f"({timing['devices']} device(s)); agent at "
                    f"{result['steps_per_s'] / timing['steps_per_s']:.2f}x",
                    flush=True,
                )
    if "ipblr" in report and "dqn" in report:
        report["ipblr_vs_dqn"] = (
            report["ipblr"]["steps_per_s"] / report["dqn"]["steps_per_s"]
        )
    report["ratios"] = ratios(report, runs)
    for label, value in report["ratios"].items():
        print(f"  {label}: {value:.2f}x")
    print(json.dumps(report))
    return 0


def row_name(run, first) -> str:
    """A row's name: the agent, and the DeepSea size for the ``deepsea=N`` rows."""
    if run.static.env_id == first.static.env_id:
        return run.static.agent
    return f"{run.static.agent} N={run.static.env.options.size}"


def ratios(report: dict, runs) -> dict[str, float]:
    """Each ``deepsea=N`` row's steps/s over the same agent's on the first env, and
    every row's over dqn's on the same env."""
    speed = {row_name(run, runs[0]): report[row_name(run, runs[0])] for run in runs}
    speed = {name: row["steps_per_s"] for name, row in speed.items()}
    out = {}
    for name, value in speed.items():
        agent, _, size = name.partition(" ")
        if size:
            out[f"{name} / {agent} on {runs[0].static.env_id}"] = value / speed[agent]
        dqn = f"dqn {size}".strip()
        if agent != "dqn" and dqn in speed:
            out[f"{name} / {dqn}"] = value / speed[dqn]
    return out


def scale_table(spec) -> list[dict]:
    """steps/s and memory of ``spec`` at each of :data:`SCALE_POINTS` seeds, printed
    as a table, up to the largest count that the memory check lets through."""
    import jax

    from ipblr_jax.harness import resources
    from ipblr_jax.harness.runner import Run
    from ipblr_jax.train import state_bytes_per_point

    parts = state_bytes_per_point(spec.static, spec.hparams[0])
    devices = jax.device_count()
    print(
        f"{spec.static.agent} on {spec.static.env_id}, {devices} device(s); "
        "one point's state: "
        + ", ".join(f"{k} {v / 2**20:.2f} MB" for k, v in parts.items())
    )
    print(
        f"{'points':>6s} {'per device':>10s} {'steps/s':>9s} {'peak MB':>8s} "
        f"{'state MB':>9s}"
    )
    rows = []
    for points in SCALE_POINTS:
        sized = dataclasses.replace(spec, seeds=points, hparams=spec.hparams[:1])
        try:
            resources.check_memory(sized)
        except ValueError as error:
            print(f"{points:6d} does not fit: {error}")
            break
        _reset_peak_memory()
        timed = Run(sized)
        timed.run()
        row = {
            "points": points,
            "points_per_device": -(-points // devices),
            "steps_per_s": timed.steps_done * points / timed.run_s,
            "peak_memory_mb": _peak_memory_mb(),
            "state_mb": parts["total"] * points / 2**20,
            "bytes_per_point": parts,
        }
        rows.append(row)
        print(
            f"{points:6d} {row['points_per_device']:10d} {row['steps_per_s']:9.0f} "
            f"{row['peak_memory_mb']:8.0f} {row['state_mb']:9.1f}",
            flush=True,
        )
    return rows


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
