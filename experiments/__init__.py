"""The experiment suite, in layers, each importing only those below it.

* :mod:`experiments.command`: the command (entry point ``python -m experiments.run``);
* :mod:`experiments.figures`: the figure layer every study shares;
* :mod:`experiments.tools`: benchmarks, profiles and one-off migrations;
* the studies, :mod:`experiments.paper` and :mod:`experiments.deepsea`, on top.

``experiments/run.py`` and ``experiments/report.py`` are the two entry points
(``python -m experiments.run``, ``python -m experiments.report``).
"""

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
