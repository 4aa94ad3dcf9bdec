"""Several processes, on one host or many: ``jax.distributed`` and the host side of a
sharded run.

With one process (the default) nothing here changes anything: every helper falls back
to the single-process call. With ``K`` processes every process runs the same program
over the global device mesh of all processes, the point axis sharded over it. Each
process builds and feeds only its own points (:func:`global_array` calls back for the
local rows only), and the program has no collective: the points never talk. Between
chunks the host loop gathers the chunk's metrics to every process (:func:`to_host`, a
few kilobytes), so that every process keeps the same history and makes the same stop
decision; only process 0 writes the result files.
"""

from __future__ import annotations

import dataclasses
import re

import jax
import numpy as np
from jax.experimental import multihost_utils

_ADDRESS = re.compile(r"^(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):(\d{1,5})$")


@dataclasses.dataclass(frozen=True)
class Processes:
    """How many processes run one command, and how they find each other.

    Attributes:
        coordinator: HOST:PORT where process 0 serves jax.distributed's coordinator;
            null: JAX's own JAX_COORDINATOR_ADDRESS, or the cluster's (SLURM, Open MPI).
        num_processes: processes in the job, each with its own devices; null: from
            the cluster, or 1 when jax.distributed is not asked for.
        process_id: this process's index, 0 to num_processes - 1; null: from the
            cluster.
        distributed: start jax.distributed even when none of the three keys above is
            given, from the environment (SLURM, Open MPI, JAX_COORDINATOR_ADDRESS).
    """

    coordinator: str | None = None
    num_processes: int | None = None
    process_id: int | None = None
    distributed: bool = False

    @classmethod
    def from_words(cls, argv) -> Processes:
        """This class's ``key=value`` words among ``argv`` (the others ignored),
        read before anything imports gymnax, whose import starts the XLA backend
        (``jax.distributed`` must start first); ``ValueError`` (one line)."""
        values: dict = {}
        for word in argv:
            name, _, text = word.partition("=")
            name, text = name.strip(), text.strip()
            if name not in _FIELD_KINDS:
                continue
            if text in ("null", "None", "~", ""):
                values[name] = None
                continue
            kind = _FIELD_KINDS[name]
            if kind is bool:
                if text.lower() not in ("true", "false"):
                    raise ValueError(f"{name} must be true or false, got {text!r}")
                values[name] = text.lower() == "true"
            elif kind is int:
                try:
                    values[name] = int(text)
                except ValueError:
                    raise ValueError(
                        f"{name} must be an integer, got {text!r}"
                    ) from None
            else:
                values[name] = text.strip("'\"")
        processes = cls(**values)
        processes.validate()
        return processes

    @property
    def requested(self) -> bool:
        """Whether ``jax.distributed.initialize`` is to run at all."""
        given = (self.coordinator, self.num_processes, self.process_id)
        return self.distributed or any(value is not None for value in given)

    def validate(self) -> None:
        """``ValueError`` (one line) on values no cluster could accept."""
        if self.num_processes is not None and self.num_processes < 1:
            raise ValueError(
                f"num_processes must be an integer >= 1, got {self.num_processes}"
            )
        if self.process_id is not None:
            top = None if self.num_processes is None else self.num_processes - 1
            if self.process_id < 0 or (top is not None and self.process_id > top):
                allowed = "an integer >= 0" if top is None else f"0 to {top}"
                raise ValueError(f"process_id must be {allowed}, got {self.process_id}")
        if self.coordinator is not None:
            match = _ADDRESS.match(self.coordinator)
            if match is None or not 0 < int(match.group(2)) < 65536:
                raise ValueError(
                    f"coordinator must be HOST:PORT with a port 1-65535 (for example "
                    f"localhost:12355), got {self.coordinator!r}"
                )


_FIELD_KINDS = {
    "coordinator": str,
    "num_processes": int,
    "process_id": int,
    "distributed": bool,
}


def initialize(processes: Processes) -> None:
    """Start ``jax.distributed`` as asked; before anything touches a device.

    Raises ``ValueError`` (one line) on bad keys, or when the processes cannot meet
    (no cluster found, the coordinator unreachable within 300 s).
    """
    processes.validate()
    if not processes.requested or jax.distributed.is_initialized():
        return
    try:
        jax.distributed.initialize(
            coordinator_address=processes.coordinator,
            num_processes=processes.num_processes,
            process_id=processes.process_id,
        )
    except (RuntimeError, ValueError, TypeError) as error:
        lines = str(error).strip().splitlines() or [type(error).__name__]
        raise ValueError(
            f"jax.distributed could not start ({lines[0]}); give coordinator=HOST:PORT "
            "num_processes=K process_id=I, or run under SLURM or Open MPI"
        ) from None


def is_lead() -> bool:
    """Process 0: the one that writes the output folder's shared files."""
    return jax.process_index() == 0


class PeerLost(RuntimeError):
    """A collective failed: another process of the run has stopped (or the network
    between them broke)."""


def _collective(fn, *args):
    try:
        return fn(*args)
    except (RuntimeError, ValueError) as error:  # jaxlib's XlaRuntimeError and gloo's
        lines = str(error).strip().splitlines() or [type(error).__name__]
        raise PeerLost(
            f"another process of this run stopped or cannot be reached ({lines[0]})"
        ) from None


def to_host(tree):
    """The whole of every array in ``tree`` as NumPy, on every process.

    One process: ``jax.device_get``. Several: an all-gather (the one collective of a
    run, once per chunk, on the chunk's metrics only).
    """
    if jax.process_count() == 1:
        return jax.device_get(tree)
    return _collective(multihost_utils.process_allgather, tree, True)


def global_array(host: np.ndarray, sharding) -> jax.Array:
    """``host`` (the same on every process) as a global array with ``sharding``; each
    process copies only the rows its own devices hold."""
    host = np.asarray(host)
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def local_rows(sharding, num_rows: int) -> slice:
    """The rows of the point axis (length ``num_rows``) that this process holds: one
    contiguous block, as the 1-D mesh over ``jax.devices()`` orders them."""
    starts = sorted(
        (index[0].start or 0, index[0].stop or num_rows)
        for index in sharding.addressable_devices_indices_map((num_rows,)).values()
    )
    for (_, stop), (start, _) in zip(starts, starts[1:], strict=False):
        if stop != start:
            raise RuntimeError(f"this process's rows are not contiguous: {starts}")
    return slice(starts[0][0], starts[-1][1])


def local_part(x: jax.Array) -> np.ndarray:
    """This process's rows of a point-sharded array, as NumPy (all of it with one
    process)."""
    if jax.process_count() == 1:
        return np.asarray(jax.device_get(x))
    shards = sorted(x.addressable_shards, key=lambda s: s.index[0].start or 0)
    return np.concatenate([np.asarray(s.data) for s in shards], axis=0)


def from_local(local: np.ndarray, sharding, global_shape) -> jax.Array:
    """Inverse of :func:`local_part`: every process passes its own rows."""
    if jax.process_count() == 1:
        return jax.device_put(local, sharding)
    return jax.make_array_from_process_local_data(sharding, local, tuple(global_shape))


def all_values(value: np.ndarray) -> np.ndarray:
    """``[K, ...]``: every process's ``value`` (of the same shape on every process)."""
    value = np.asarray(value)
    if jax.process_count() == 1:
        return value[None]
    return np.asarray(_collective(multihost_utils.process_allgather, value))


def any_process(flag: bool) -> bool:
    """True on every process if ``flag`` is true on any."""
    return bool(np.any(all_values(np.array(bool(flag)))))


def from_lead(value: int) -> int:
    """Process 0's ``value`` on every process."""
    if jax.process_count() == 1:
        return int(value)
    return int(_collective(multihost_utils.broadcast_one_to_all, np.int32(value)))


def barrier(name: str) -> None:
    """Wait until every process has got here (nothing with one process)."""
    if jax.process_count() > 1:
        _collective(multihost_utils.sync_global_devices, name)
