"""The on-disk format of an offline dataset: a memory-mapped TensorDict plus a metadata file.

Layout of a dataset directory (TorchRL's offline-dataset style, e.g. ``MinariExperienceReplay``)::

    DIR/
      meta.json   # format version, task, preset, seed, counts, statistics, and per array its
                  # file, dtype, shape, size and SHA-256 digests (whole file and sampled blocks)
      data/       # TensorDict.memmap of the flat [num_frames] frames (uint8 pixels)

This module holds the format (its constants, the integrity records, reading ``meta.json`` and
mapping one array read-only after checking it) and its errors; writing is
:mod:`torchrl_jepa.data.writing`, loading a whole dataset :func:`torchrl_jepa.data.load_dataset`.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict

FORMAT_VERSION = 2  # 2: per-array integrity records in meta.json
META_FILE = "meta.json"
DATA_DIR = "data"
REQUIRED_KEYS = ("pixels", "action", "episode", "step", ("next", "done"))
VERIFY_MODES = ("size", "fast", "full")
SAMPLED_BLOCK_BYTES = 1 << 16  # bytes per sampled block of the fast digest
SAMPLED_BLOCKS = 32  # per array; arrays of up to 2 MiB (BYTES x BLOCKS) are hashed whole


def trajectory_fields(n: int, frames: int) -> dict:
    """The bookkeeping keys of ``n`` trajectories of ``frames`` frames stored flat, trajectory-
    major: ``episode``, ``step`` and ``("next", "done" | "truncated")`` True on each last frame
    (``"terminated"`` never: the data are time-limited walks)."""
    last = torch.zeros(n, frames, 1, dtype=torch.bool)
    last[:, -1] = True
    return {
        "episode": torch.arange(n)[:, None].expand(n, frames).reshape(-1).contiguous(),
        "step": torch.arange(frames)[None].expand(n, frames).reshape(-1).contiguous(),
        ("next", "done"): last.reshape(-1, 1),
        ("next", "truncated"): last.reshape(-1, 1).clone(),
        ("next", "terminated"): torch.zeros(n * frames, 1, dtype=torch.bool),
    }


class DatasetError(ValueError):
    """A dataset directory is missing, incomplete, corrupt or of another format or task."""


class DatasetSettingsError(DatasetError):
    """A dataset of the right task generated with other settings (trajectory count, length,
    seed) than asked for; ``differing``: ``"seed 5 (want 0)"`` per setting."""

    def __init__(self, path: str | os.PathLike, differing: list[str]):
        super().__init__(
            f"dataset {path} was generated with other settings: {', '.join(differing)}"
        )
        self.differing = differing


class DatasetFormatError(DatasetError):
    """A dataset written in another format version (``version``: the one it was written in)."""

    def __init__(self, message: str, version: Any):
        super().__init__(message)
        self.version = version


def regenerate_command(path: str | os.PathLike, meta: dict[str, Any] | None = None) -> str:
    """The CLI command that writes the dataset ``meta`` describes to ``path`` again."""
    meta = meta or {}
    args = ["python -m torchrl_jepa.data generate"]
    if "preset" in meta:
        args.append(f"--task {meta['preset']}")
    else:
        args.append("--task TASK")
    if meta.get("layout_mode"):
        args.append(f"--layout {meta['layout_mode']}")
    if "num_trajectories" in meta:
        args.append(f"--num-trajectories {meta['num_trajectories']}")
    if "frames_per_trajectory" in meta:
        args.append(f"--length {int(meta['frames_per_trajectory']) - 1}")
    if "seed" in meta:
        args.append(f"--seed {meta['seed']}")
    return " ".join(args + [f"--out {path}", "--overwrite"])


def dataset_error(path: Path, problem: str, meta: dict[str, Any] | None = None) -> DatasetError:
    return DatasetError(
        f"dataset {path}: {problem}; regenerate it with `{regenerate_command(path, meta)}`"
    )


# ---- integrity records


def _file_of(key: str | tuple[str, ...]) -> str:
    """``data/``-relative file of a TensorDict.memmap leaf (``("next", "done")`` ->
    ``next/done.memmap``)."""
    key = (key,) if isinstance(key, str) else key
    return "/".join(key) + ".memmap"


def digest(file: Path, size: int, sampled: bool) -> str:
    """SHA-256 of the whole file, or of ``SAMPLED_BLOCKS`` evenly spaced blocks when ``sampled``
    (small files are hashed whole either way)."""
    h = hashlib.sha256()
    with open(file, "rb") as f:
        if sampled and size > SAMPLED_BLOCK_BYTES * SAMPLED_BLOCKS:
            stride = (size - SAMPLED_BLOCK_BYTES) // (SAMPLED_BLOCKS - 1)
            for i in range(SAMPLED_BLOCKS):
                f.seek(i * stride)
                h.update(f.read(SAMPLED_BLOCK_BYTES))
        else:
            while chunk := f.read(1 << 22):
                h.update(chunk)
    return h.hexdigest()


def array_records(root: Path, data: TensorDict) -> dict[str, dict[str, Any]]:
    """Per leaf of ``data`` (written under ``root``): file, dtype, shape, bytes and digests."""
    records = {}
    for key in data.keys(include_nested=True, leaves_only=True):
        name = _file_of(key)
        file, tensor = root / name, data.get(key)
        size = file.stat().st_size
        if size != tensor.numel() * tensor.element_size():
            raise RuntimeError(f"{file} holds {size} bytes, expected {tensor.numel()} elements")
        records[name.removesuffix(".memmap")] = {
            "file": f"{DATA_DIR}/{name}",
            "dtype": str(tensor.dtype).removeprefix("torch."),
            "shape": list(tensor.shape),
            "bytes": size,
            "sha256": digest(file, size, sampled=False),
            "sha256_sampled": digest(file, size, sampled=True),
        }
    return records


# ---- reading


def read_meta(path: Path) -> dict[str, Any]:
    if not path.is_dir():
        raise DatasetError(
            f"dataset directory {path} does not exist; generate it with "
            f"`python -m torchrl_jepa.data generate --task TASK --out {path}`"
        )
    meta_path = path / META_FILE
    if not meta_path.is_file() or not (path / DATA_DIR).is_dir():
        raise dataset_error(path, f"the directory is incomplete (no {META_FILE} or {DATA_DIR}/)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise dataset_error(path, f"{meta_path} is not readable JSON ({err})") from None
    if not isinstance(meta, dict):
        raise dataset_error(path, f"{meta_path} does not hold a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        problem = f"format version {version!r}; this library reads version {FORMAT_VERSION}"
        raise DatasetFormatError(str(dataset_error(path, problem, meta)), version)
    for field in ("num_frames", "num_trajectories", "frames_per_trajectory", "arrays"):
        if field not in meta:
            raise dataset_error(path, f"{meta_path} lacks {field!r}", meta)
    for field in ("num_frames", "num_trajectories", "frames_per_trajectory"):
        value = meta[field]
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise dataset_error(
                path, f"{meta_path} gives {field!r} as {value!r}, not a count", _safe(meta)
            )
    return meta


def _safe(meta: dict[str, Any]) -> dict[str, Any]:
    """``meta`` without the counts that are not counts (for :func:`regenerate_command`)."""
    counts = ("num_trajectories", "frames_per_trajectory", "seed")
    return {
        k: v
        for k, v in meta.items()
        if k not in counts or (isinstance(v, int) and not isinstance(v, bool))
    }


def array_file(path: Path, name: str, record: dict[str, Any], meta: dict | None = None) -> Path:
    """The file of the array ``name`` of the dataset ``path``: its record's ``file``, which must
    lie inside the dataset's ``data/`` folder (a ``meta.json`` cannot point a reader, or a
    replacement, at a file anywhere else: ``..``, absolute paths and links out are refused)."""
    rel = record.get("file")
    if not isinstance(rel, str) or not rel.startswith(f"{DATA_DIR}/") or rel.endswith("/"):
        raise dataset_error(
            path, f"{META_FILE} gives the array {name!r} the file {rel!r}, not one in {DATA_DIR}/"
        )
    parts = Path(rel).parts
    root = (path / DATA_DIR).resolve()
    file = path / rel
    if os.path.isabs(rel) or ".." in parts or not file.resolve().is_relative_to(root):
        raise dataset_error(
            path,
            f"{META_FILE} points the array {name!r} outside the dataset's {DATA_DIR}/ folder"
            f" ({rel!r}); refusing to read it",
        )
    return file


def open_array(
    path: Path, name: str, record: dict[str, Any], verify: str, meta: dict
) -> torch.Tensor:
    """Map one array read-only after checking it against its ``record``."""
    file = array_file(path, name, record, meta)
    if not file.is_file():
        raise dataset_error(path, f"{file} is missing", meta)
    size = file.stat().st_size
    if size != record["bytes"]:
        raise dataset_error(
            path,
            f"{file} holds {size} bytes, {META_FILE} recorded {record['bytes']} (truncated or"
            " replaced)",
            meta,
        )
    if verify != "size":
        key = "sha256" if verify == "full" else "sha256_sampled"
        if digest(file, size, sampled=verify == "fast") != record[key]:
            raise dataset_error(
                path,
                f"the content of {file} differs from what was written ({key} mismatch: the file"
                " was modified or corrupted)",
                meta,
            )
    try:
        dtype = getattr(torch, record["dtype"])
        numel = size // torch.empty((), dtype=dtype).element_size()
        # shared=False: a private, copy-on-write mapping of a file opened read-only
        tensor = torch.from_file(str(file), shared=False, size=numel, dtype=dtype)
        return tensor.view(record["shape"])
    except (AttributeError, RuntimeError, TypeError) as err:
        raise dataset_error(
            path, f"{file} cannot be mapped as {record['dtype']} {record['shape']} ({err})", meta
        ) from None
