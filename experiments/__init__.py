"""The experiment suite: the commands, the studies and their figure layer."""

import os

DEVICE_COUNT_FLAG = "--xla_force_host_platform_device_count"


def default_host_devices() -> None:
    """Each CPU core a host device (so that a run shards its points over them), unless
    ``XLA_FLAGS`` already sets the count; the user's other flags are kept. Call it
    before jax is imported (the commands do, only when run as programs)."""
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICE_COUNT_FLAG not in flags:
        os.environ["XLA_FLAGS"] = (
            f"{flags} {DEVICE_COUNT_FLAG}={os.cpu_count()}".strip()
        )
