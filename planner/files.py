"""Atomic file writes and checksums: every file ``planner`` writes goes through here.

A write goes to a temporary file in the target's folder, is flushed and fsync'ed, then renamed over
the target (``os.replace``, atomic on POSIX): a failure at any point (full disk, size limit, Ctrl-C)
leaves the old file as it was and no temporary behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

import numpy as np

from .errors import PlannerError


def _default_mode() -> int:
    """Permissions a new file gets from the umask (``mkstemp`` makes 0600)."""
    umask = os.umask(0o022)
    os.umask(umask)
    return 0o666 & ~umask


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "w", newline: str | None = None) -> Iterator[IO]:
    """``with atomic_open(path, "w" | "wb") as f``: ``f`` is a temporary beside ``path``, renamed over it
    when the block ends without an exception; on any exception the temporary is removed and ``path`` is
    untouched. The folder is created if missing; an existing file's permissions are kept."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open mode must be 'w' or 'wb'; got {mode!r}")
    path = Path(path)
    if path.is_dir():
        raise PlannerError(f"cannot write '{path}': it is a folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    file_mode = path.stat().st_mode & 0o777 if path.is_file() else _default_mode()
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, mode, newline=newline) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, file_mode)
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno is not None and exc.filename is None:  # write() names no file
            exc.filename = str(path)
        raise


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    with atomic_open(path, "w") as f:
        f.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as f:
        f.write(data)
    return Path(path)


def write_json(path: str | os.PathLike, data, indent: int | None = 2) -> Path:
    """Serialise ``data`` first (a value JSON cannot hold fails before any file is touched), then write."""
    return write_text(path, json.dumps(data, indent=indent))


def save_npz(path: str | os.PathLike, **arrays) -> str:
    """Write plain arrays (no object arrays: loading never needs pickle) as ``.npz`` atomically; returns
    the SHA-256 of the bytes written, for metadata that names the arrays it belongs to."""
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise PlannerError(f"array '{key}' holds Python objects; only plain numeric or string arrays are saved")
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    data = buffer.getvalue()
    write_bytes(path, data)
    return hashlib.sha256(data).hexdigest()


def sha256(path: str | os.PathLike) -> str:
    """SHA-256 of a file's bytes (hex)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def save_figure(fig, path: str | os.PathLike, **savefig_kwargs) -> Path:
    """A Matplotlib figure to ``path`` atomically (format from the suffix), rendered in memory first."""
    path = Path(path)
    buffer = io.BytesIO()
    fig.savefig(buffer, format=path.suffix.lstrip(".").lower() or "png", **savefig_kwargs)
    return write_bytes(path, buffer.getvalue())
