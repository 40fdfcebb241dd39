"""Atomic file writes: a reader sees the old file or the whole new one, never half of it."""

from __future__ import annotations

import json
import os
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any

import torch

__all__ = ["atomic_torch_save", "atomic_write", "atomic_write_bytes", "atomic_write_json"]


def atomic_write(
    path: str | os.PathLike,
    write: Callable[[IO[bytes]], None],
    keep_previous: str | os.PathLike | None = None,
) -> Path:
    """Call ``write(f)`` on a temporary file beside ``path``, fsync it, then rename it onto
    ``path`` (atomic on POSIX; the folder is created if missing); on any error the temporary
    file is removed. With ``keep_previous``, the file ``path`` held before is renamed there
    first (a reader finds ``path`` or, for a moment, only ``keep_previous``)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    try:
        with open(tmp, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if keep_previous is not None and path.exists():
            os.replace(path, keep_previous)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def atomic_write_bytes(path: str | os.PathLike, payload: bytes) -> Path:
    return atomic_write(path, lambda f: f.write(payload))


def atomic_write_json(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    text = json.dumps(payload, indent=2, sort_keys=True, default=float)
    return atomic_write_bytes(path, text.encode())


def atomic_torch_save(
    obj: Any, path: str | os.PathLike, keep_previous: str | os.PathLike | None = None
) -> Path:
    return atomic_write(path, lambda f: torch.save(obj, f), keep_previous)
