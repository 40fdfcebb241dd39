"""Atomic file writes: a reader sees the old file or the whole new one, never half of it."""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

__all__ = ["atomic_torch_save", "atomic_write", "atomic_write_bytes", "atomic_write_json"]


def _check_space(path: Path, need_bytes: int) -> None:
    folder = next(p for p in (path.parent, *path.parent.parents) if p.exists())
    free = shutil.disk_usage(folder).free
    if free < need_bytes:
        raise OSError(
            errno.ENOSPC,
            f"cannot write {path}: No space left on device ({need_bytes / 2**20:.1f} MiB"
            f" needed, {free / 2**20:.1f} MiB free)",
        )


def atomic_write(
    path: str | os.PathLike,
    write: Callable[[IO[bytes]], None],
    keep_previous: str | os.PathLike | None = None,
    need_bytes: int = 0,
) -> Path:
    """Call ``write(f)`` on a temporary file beside ``path``, fsync it, then rename it onto
    ``path`` (atomic on POSIX; the folder is created if missing); on any error the temporary
    file is removed. With ``keep_previous``, the file ``path`` held before is renamed there
    first (a reader finds ``path`` or, for a moment, only ``keep_previous``).

    Raises:
        OSError: the file system has less than ``need_bytes`` free (checked before writing), or
            the write failed (e.g. ``ENOSPC``); the message names ``path``.
    """
    path = Path(path)
    _check_space(path, need_bytes)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous is not None and path.exists():
            os.replace(path, keep_previous)
        os.replace(tmp, path)
    except OSError as err:
        raise OSError(err.errno, f"cannot write {path}: {err.strerror or err}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_bytes(
    path: str | os.PathLike, payload: bytes, keep_previous: str | os.PathLike | None = None
) -> Path:
    """Write ``payload`` atomically (refused before any byte is written if it does not fit)."""
    return atomic_write(path, lambda f: f.write(payload), keep_previous, need_bytes=len(payload))


def atomic_write_json(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    text = json.dumps(payload, indent=2, sort_keys=True, default=float)
    return atomic_write_bytes(path, text.encode())


def atomic_torch_save(
    obj: Any, path: str | os.PathLike, keep_previous: str | os.PathLike | None = None
) -> Path:
    """``torch.save`` atomically, serialised in memory first: a full disk fails with one
    ``OSError`` naming ``path``, not inside torch's zip writer."""
    buffer = io.BytesIO()
    torch.save(obj, buffer)
    return atomic_write_bytes(path, buffer.getbuffer(), keep_previous)
