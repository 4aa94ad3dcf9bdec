"""Checkpoint files: a flat dict of NumPy arrays, written atomically, with a checksum.

Why not orbax: the state a process saves is a pytree of arrays on its own host
(``Run.snapshot`` flattens it to a dict of NumPy arrays; with several processes each
saves its own points, see :mod:`experiments.command.folder`). An uncompressed ``.npz``
holds that bit for bit, is small and readable with NumPy alone, and a SHA-256 over its
entries together with a write to a temporary file, ``fsync`` and ``os.replace`` in the
same folder make it crash-safe: a reader sees the old file or the new one, never a mix,
and a truncated or corrupt file is detected rather than loaded. Orbax's asynchronous,
multi-host and sharded-array machinery would write the same per-process shards with a
new dependency; it buys nothing here.

The checksum is stored inside the file, as the entry ``CHECKSUM_KEY``, computed over
every other entry's name, dtype, shape and bytes in sorted order.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import IO

import numpy as np

CHECKSUM_KEY = "__sha256__"


class CheckpointError(ValueError):
    """A checkpoint file that cannot be read back: missing, truncated or corrupt."""


def checksum(arrays: Mapping[str, np.ndarray]) -> str:
    """SHA-256 hex digest of the entries (names, dtypes, shapes and bytes), sorted."""
    digest = hashlib.sha256()
    for name in sorted(arrays):
        if name == CHECKSUM_KEY:
            continue
        value = np.ascontiguousarray(arrays[name])
        digest.update(f"{name}\0{value.dtype.str}\0{value.shape}\0".encode())
        digest.update(value.tobytes())
    return digest.hexdigest()


def fsync_directory(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a no-op where folders cannot be opened)."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def temporary_name(path: Path) -> str:
    """The prefix of :func:`atomic_write`'s temporary files for ``path``."""
    return f".{path.name}."


def atomic_write(path: str | os.PathLike, write: Callable[[IO[bytes]], None]) -> None:
    """Write ``path`` through ``write(file)``: temporary file, fsync, ``os.replace``.

    A crash at any point leaves either the old ``path`` or the new one (and perhaps a
    stray temporary file named ``.<name>.*.tmp``), never a half-written ``path``.
    """
    path = Path(path)
    fd, temp = tempfile.mkstemp(
        dir=path.parent, prefix=temporary_name(path), suffix=".tmp"
    )
    try:
        # mkstemp's 0600 would hide results from the rest of a group: use the umask.
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as file:
            write(file)
            file.flush()
            os.fsync(file.fileno())
        os.replace(temp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(temp)
        raise
    fsync_directory(path.parent)


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def remove_stale_temporaries(folder: str | os.PathLike, pattern: str = "*") -> None:
    """Delete the temporaries a killed :func:`atomic_write` left for ``pattern``."""
    for stray in Path(folder).glob(f".{pattern}.*.tmp"):
        with contextlib.suppress(OSError):
            stray.unlink()


def save(path: str | os.PathLike, arrays: Mapping[str, np.ndarray]) -> None:
    """Save ``arrays`` atomically, an uncompressed ``.npz`` with its checksum inside."""
    arrays = {name: np.asarray(value) for name, value in arrays.items()}
    if CHECKSUM_KEY in arrays:
        raise ValueError(f"{CHECKSUM_KEY!r} is reserved for the checksum")
    for name, value in arrays.items():
        if value.dtype == object:
            raise ValueError(
                f"entry {name!r} has dtype object; only plain arrays are saved"
            )
    entries = {**arrays, CHECKSUM_KEY: np.array(checksum(arrays))}
    atomic_write(path, lambda file: np.savez(file, **entries))


def load(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Load a file written by :func:`save`; ``CheckpointError`` naming a bad one."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError as error:
        raise CheckpointError(f"checkpoint {path} does not exist") from error
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as error:
        raise CheckpointError(
            f"checkpoint {path} is corrupt or truncated ({type(error).__name__}: "
            f"{_first_line(error)})"
        ) from error
    stored = arrays.pop(CHECKSUM_KEY, None)
    if stored is None:
        raise CheckpointError(
            f"checkpoint {path} has no checksum entry {CHECKSUM_KEY!r}"
        )
    if str(stored) != checksum(arrays):
        raise CheckpointError(
            f"checkpoint {path} is corrupt: its checksum does not match"
        )
    return arrays


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else "no details"
