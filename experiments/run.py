"""``python -m experiments.run key=value ...``: the command's entry point.

It sets up the process before jax and gymnax are imported (each CPU core a device,
unless ``XLA_FLAGS`` sets the count; jax.distributed started from the words), then runs
:func:`experiments.command.run.main`, where the command's code is.
"""

from __future__ import annotations

import os
import sys

import experiments

# Before jax is imported: each CPU core a device, unless XLA_FLAGS sets the count.
if __name__ == "__main__":
    experiments.default_host_devices()

from ipblr_jax.harness import distributed  # noqa: E402  (imports jax only, not gymnax)

# jax.distributed starts before gymnax is imported: importing gymnax starts XLA.
if __name__ == "__main__" and not {"-h", "--help"} & set(sys.argv[1:]):
    try:
        distributed.initialize(distributed.Processes.from_words(sys.argv[1:]))
    except ValueError as _error:
        print(f"error: {_error}", file=sys.stderr)
        sys.exit(2)

from experiments.command.run import main  # noqa: E402

if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    # A stopped run may leave a compiled call running on the device: leave at once
    # rather than wait for it at interpreter exit (the checkpoint is already whole).
    os._exit(code)
