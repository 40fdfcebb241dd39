"""Writing an offline dataset atomically, and removing the leftovers of interrupted writers.

Writing goes to a hidden temporary directory (``.DIR.tmp-HOST-PID-*``) that is renamed into place
only once complete, so an interrupted write never leaves a loadable dataset behind; leftovers of
writers that are gone are removed by the next write.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
import socket
import uuid
import warnings
from pathlib import Path
from typing import Any

from tensordict import TensorDict

from torchrl_jepa.data.format import (
    DATA_DIR,
    FORMAT_VERSION,
    META_FILE,
    DatasetError,
    array_file,
    array_records,
)


def _writer_tag() -> str:
    return f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _writer_gone(tag: str) -> bool:
    """Whether the writer of a ``HOST-PID-HEX`` tag is gone (pre-tag names count as gone; other
    hosts' writers are assumed alive)."""
    host, _, rest = tag.rpartition("-")[0].rpartition("-")
    pid = rest if host else ""
    if not pid.isdigit():
        return True
    if host != socket.gethostname():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def remove_stale_writes(path: str | os.PathLike) -> list[Path]:
    """Remove the ``.NAME.tmp-*`` / ``.NAME.old-*`` leftovers of ``path`` whose writer is gone
    (killed mid-write); returns what was removed."""
    path = Path(path)
    removed = []
    if not path.parent.is_dir():
        return removed
    for kind in ("tmp", "old"):
        for leftover in path.parent.glob(f".{path.name}.{kind}-*"):
            if _writer_gone(leftover.name.split(f".{kind}-", 1)[1]):
                _remove(leftover)
                removed.append(leftover)
    return removed


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def check_writable(path: str | os.PathLike, need_bytes: int = 0) -> None:
    """Raise ``PermissionError`` naming ``path`` if a dataset cannot be written there, and
    ``OSError`` (``ENOSPC``) if its file system has less than ``need_bytes`` free (checked
    before generating, which can take minutes)."""
    path = Path(path)
    parent = path.parent
    blocker = next((p for p in (parent, *parent.parents) if p.exists()), None)
    if blocker is not None and not blocker.is_dir():
        raise PermissionError(
            f"cannot write a dataset to {path}: {blocker} is a file, not a folder"
        )
    try:
        parent.mkdir(parents=True, exist_ok=True)
        probe = parent / f".{path.name}.probe-{_writer_tag()}"
        probe.mkdir()
        probe.rmdir()
    except OSError as err:
        raise PermissionError(
            f"cannot write a dataset to {path}: {parent} is not writable ({err.strerror or err})"
        ) from None
    check_free_space(parent, need_bytes, f"the dataset {path}")


def check_free_space(folder: str | os.PathLike, need_bytes: int, what: str) -> None:
    """Raise ``OSError`` (``ENOSPC``) naming ``what`` if ``folder``'s file system has less
    than ``need_bytes`` (plus 5 % and 1 MiB of headroom) free."""
    free = shutil.disk_usage(folder).free
    if need_bytes and free < 1.05 * need_bytes + 2**20:
        raise OSError(
            errno.ENOSPC,
            f"not enough free space for {what}: it needs about {need_bytes / 2**20:.1f} MiB,"
            f" {free / 2**20:.1f} MiB are free on the file system of {folder}; free some space"
            " or write elsewhere",
        )


def dataset_bytes(data: TensorDict) -> int:
    """Bytes the arrays of ``data`` take on disk."""
    return sum(t.numel() * t.element_size() for t in data.values(True, True))


def _refuse(path: Path, why: str) -> FileExistsError:
    return FileExistsError(f"refusing to overwrite {path}: {why}")


def dataset_files(path: str | os.PathLike) -> list[Path]:
    """The files of the dataset ``path`` that this library wrote: ``meta.json``, each array file
    its integrity records list (inside ``data/``) and tensordict's ``meta.json`` beside them.

    Raises:
        FileExistsError: ``path`` is not a dataset this library wrote (no ``meta.json`` of
            ours), its records point outside ``data/``, or it holds any other file (named): a
            replacement would delete it.
    """
    path = Path(path)
    if not path.is_dir() or path.is_symlink():
        kind = "a link" if path.is_symlink() else "a file"
        raise _refuse(
            path,
            f"it is {kind}, not a dataset folder (remove it yourself if it should go, or write"
            " the dataset elsewhere)",
        )
    try:
        meta = json.loads((path / META_FILE).read_text())
    except (OSError, UnicodeDecodeError, ValueError):
        meta = None
    version = meta.get("format_version") if isinstance(meta, dict) else None
    if isinstance(version, bool) or not isinstance(version, int) or "num_frames" not in meta:
        entries = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())
        listing = ", ".join(entries[:8]) + (f" and {len(entries) - 8} more" if entries[8:] else "")
        raise _refuse(
            path,
            f"it is not a dataset written by torchrl_jepa (no {META_FILE} of ours); it holds"
            f" {listing}. Write the dataset elsewhere",
        )
    own = {path / META_FILE}
    records = meta.get("arrays")
    if version >= 2:  # every array file is listed
        if not isinstance(records, dict):
            raise _refuse(path, f"its {META_FILE} has no integrity records")
        for name, record in records.items():
            try:
                own.add(array_file(path, name, record if isinstance(record, dict) else {}))
            except DatasetError as err:
                raise _refuse(path, str(err)) from None
    else:  # format 1 had no records: its arrays are the .memmap files under data/
        own |= set((path / DATA_DIR).rglob("*.memmap"))
    own |= {f.parent / META_FILE for f in own if f.parent != path}  # tensordict's own
    foreign = sorted(
        str(f.relative_to(path))
        for f in path.rglob("*")
        if (f.is_file() or f.is_symlink()) and f not in own
    )
    if foreign:
        more = f" and {len(foreign) - 8} more" if foreign[8:] else ""
        raise _refuse(
            path,
            f"it also holds files that are not the dataset's: {', '.join(foreign[:8])}{more}."
            " Move them out first",
        )
    return sorted(f for f in own if f.is_file())


def check_replaceable(path: str | os.PathLike) -> None:
    """Raise ``FileExistsError`` unless ``path`` is missing, an empty folder or a dataset this
    library wrote and holding nothing else (:func:`dataset_files`): ``overwrite`` never deletes
    anything else."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        return
    if path.is_dir() and not path.is_symlink() and not any(path.iterdir()):
        return
    dataset_files(path)


def _remove_dataset(path: Path) -> None:
    """Remove the files :func:`dataset_files` lists, then the folders they leave empty; a file
    that appeared meanwhile keeps its folder (warned)."""
    try:
        files = dataset_files(path)
    except FileExistsError as err:
        warnings.warn(f"{path} kept: {err}", stacklevel=3)
        return
    for file in files:
        file.unlink(missing_ok=True)
    for folder in sorted((p for p in path.rglob("*") if p.is_dir()), key=lambda p: -len(p.parts)):
        with contextlib.suppress(OSError):
            folder.rmdir()
    try:
        path.rmdir()
    except OSError:
        warnings.warn(f"{path} kept: files appeared in it while it was replaced", stacklevel=3)


def save_dataset(
    data: TensorDict, meta: dict[str, Any], path: str | os.PathLike, overwrite: bool = False
) -> Path:
    """Write ``data`` (flat ``[num_frames]``) and ``meta`` to ``path`` atomically, with the
    integrity record of every array; removes leftovers of earlier interrupted writes (warns).

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False, or ``overwrite`` would
            delete something that is not a dataset (:func:`check_replaceable`).
        PermissionError: ``path``'s folder is not writable.
        OSError: ``ENOSPC``: too little free space (checked first), or a write failed (the
            message names the dataset; nothing half-written is left).
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(
            f"dataset directory {path} already exists (overwrite=True, or --overwrite on the"
            " command line, replaces it)"
        )
    check_replaceable(path)
    check_writable(path, dataset_bytes(data))
    removed = remove_stale_writes(path)
    if removed:
        names = ", ".join(p.name for p in removed)
        warnings.warn(f"removed leftovers of interrupted writes of {path}: {names}", stacklevel=2)
    tmp = path.parent / f".{path.name}.tmp-{_writer_tag()}"
    try:
        data.memmap(tmp / DATA_DIR)
        meta = {
            "format_version": FORMAT_VERSION,
            **meta,
            "arrays": array_records(tmp / DATA_DIR, data),
        }
        with open(tmp / META_FILE, "w") as f:
            json.dump(meta, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        if path.is_dir() and not any(path.iterdir()):
            path.rmdir()
        if path.exists() or path.is_symlink():
            old = path.parent / f".{path.name}.old-{_writer_tag()}"
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)  # put the previous dataset back
                raise
            _remove_dataset(old)
        else:
            os.replace(tmp, path)
    except OSError as err:
        raise OSError(
            err.errno, f"cannot write the dataset {path}: {err.strerror or err}"
        ) from None
    finally:
        _remove(tmp)
    return path
