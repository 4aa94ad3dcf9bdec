"""Resources a run needs, estimated from its config before anything compiles.

On CPU the host devices share the host's memory; on accelerators each device has its
own. ``check_memory`` refuses, in one line with the estimate, a run that cannot fit.
"""

from __future__ import annotations

import os

import jax

from ipblr_jax.harness.program import point_devices
from ipblr_jax.train import state_bytes_per_point

# Peak memory over the training state's own bytes: the state, the copy a non-donated
# call makes, the host's copy at a checkpoint, and temporaries (measured: README).
MEMORY_FACTOR = 4.0


def memory_estimate(spec) -> dict:
    """What a run needs in device memory, from its config, before anything compiles.

    Per point: the training state by part
    (:func:`ipblr_jax.train.state_bytes_per_point`) times :data:`MEMORY_FACTOR`, times
    the points per device; on CPU the devices share the host's memory, so all of this
    process's points count against what the host has available.
    """
    per_point = state_bytes_per_point(spec.static, spec.hparams[0])
    # The points are sharded over point_devices (every device of every process
    # under jax.distributed); this process holds its own of them.
    used = point_devices(spec.num_points)
    devices = [device for device in used if device.process_index == jax.process_index()]
    per_device = -(-spec.num_points // len(used))
    needed = per_point["total"] * MEMORY_FACTOR * per_device
    platform = devices[0].platform
    if platform == "cpu":
        needed, available = needed * len(devices), _host_available_bytes()
    else:
        available = (devices[0].memory_stats() or {}).get("bytes_limit")
    return {
        "per_point": per_point,
        "points_per_device": per_device,
        "devices": len(devices),
        "platform": platform,
        "needed": int(needed),
        "available": available,
    }


def check_memory(spec) -> None:
    """``ValueError`` (one line, with the estimate) if the run cannot fit in memory."""
    estimate = memory_estimate(spec)
    available = estimate["available"]
    if available is None or estimate["needed"] <= available:
        return
    parts = estimate["per_point"]
    where = "the host" if estimate["platform"] == "cpu" else "each device"
    raise ValueError(
        f"this run needs about {_gb(estimate['needed'])} of memory but {where} has "
        f"{_gb(available)} available: {spec.num_points} points "
        f"({estimate['points_per_device']} per device) x {_mb(parts['total'])} "
        "of state "
        f"each (buffer {_mb(parts['buffer'])}, agent {_mb(parts['agent'])}, "
        f"params and optimizer {_mb(parts['params'] + parts['optimizer'])}) x "
        f"{MEMORY_FACTOR:g} for copies in flight; use fewer seeds or points, or a "
        "smaller buffer_size"
    )


def _gb(n: float) -> str:
    return f"{n / 2**30:.1f} GB"


def _mb(n: float) -> str:
    return f"{n / 2**20:.1f} MB"


def _host_available_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as file:
            for line in file:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    try:
        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None
