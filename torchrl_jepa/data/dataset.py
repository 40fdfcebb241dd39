"""On-disk offline datasets: a memory-mapped TensorDict plus a small metadata file.

Layout of a dataset directory (TorchRL's offline-dataset style, e.g. ``MinariExperienceReplay``)::

    DIR/
      meta.json   # format version, task, preset, seed, counts, statistics, and per array its
                  # file, dtype, shape, size and SHA-256 digests (whole file and sampled blocks)
      data/       # TensorDict.memmap of the flat [num_frames] frames (uint8 pixels)

Writing goes to a hidden temporary directory (``.DIR.tmp-HOST-PID-*``) that is renamed into place
only once complete, so an interrupted write never leaves a loadable dataset behind; leftovers of
writers that are gone are removed by the next write. Loading never writes: every array is mapped
read-only (copy-on-write) after its size, and by default a sample of its content, is checked
against ``meta.json``; ``verify="full"`` hashes every byte.
"""

from __future__ import annotations

import errno
import hashlib
import json
import os
import shutil
import socket
import uuid
import warnings
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import ImmutableDatasetWriter, SliceSampler, TensorDictReplayBuffer
from tqdm.auto import tqdm

from torchrl_jepa.data.goals import TrajectoryGoals
from torchrl_jepa.data.storage import FrameStorage
from torchrl_jepa.device import autocast, module_device, to_device

FORMAT_VERSION = 2  # 2: per-array integrity records in meta.json
META_FILE = "meta.json"
DATA_DIR = "data"
REQUIRED_KEYS = ("pixels", "action", "episode", "step", ("next", "done"))
VERIFY_MODES = ("size", "fast", "full")
_BLOCK = 1 << 16  # bytes per sampled block of the fast digest
_BLOCKS = 32  # sampled blocks per array (arrays up to _BLOCK * _BLOCKS bytes are hashed whole)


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


def _error(path: Path, problem: str, meta: dict[str, Any] | None = None) -> DatasetError:
    return DatasetError(
        f"dataset {path}: {problem}; regenerate it with `{regenerate_command(path, meta)}`"
    )


# ---- integrity records


def _file_of(key: str | tuple[str, ...]) -> str:
    """``data/``-relative file of a TensorDict.memmap leaf (``("next", "done")`` ->
    ``next/done.memmap``)."""
    key = (key,) if isinstance(key, str) else key
    return "/".join(key) + ".memmap"


def _digest(file: Path, size: int, sampled: bool) -> str:
    """SHA-256 of the whole file, or of ``_BLOCKS`` evenly spaced blocks when ``sampled`` (small
    files are hashed whole either way)."""
    h = hashlib.sha256()
    with open(file, "rb") as f:
        if sampled and size > _BLOCK * _BLOCKS:
            stride = (size - _BLOCK) // (_BLOCKS - 1)
            for i in range(_BLOCKS):
                f.seek(i * stride)
                h.update(f.read(_BLOCK))
        else:
            while chunk := f.read(1 << 22):
                h.update(chunk)
    return h.hexdigest()


def _array_records(root: Path, data: TensorDict) -> dict[str, dict[str, Any]]:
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
            "sha256": _digest(file, size, sampled=False),
            "sha256_sampled": _digest(file, size, sampled=True),
        }
    return records


# ---- writing, and the leftovers of interrupted writers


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


def check_replaceable(path: str | os.PathLike) -> None:
    """Raise ``FileExistsError`` unless ``path`` is missing, an empty folder or a dataset this
    library wrote (a folder holding only ``meta.json`` and ``data/``): ``overwrite`` never
    deletes anything else."""
    path = Path(path)
    if not path.exists():
        return
    if not path.is_dir():
        raise FileExistsError(
            f"refusing to overwrite {path}: it is a file, not a dataset folder (remove it"
            " yourself if it should go, or write the dataset elsewhere)"
        )
    entries = sorted(p.name + ("/" if p.is_dir() else "") for p in path.iterdir())
    ours = {META_FILE, f"{DATA_DIR}/"}
    listing = ", ".join(entries[:8]) + (f" and {len(entries) - 8} more" if len(entries) > 8 else "")
    if entries and META_FILE not in entries:
        raise FileExistsError(
            f"refusing to overwrite {path}: it is not a dataset written by torchrl_jepa (no"
            f" {META_FILE}); it holds {listing}. Write the dataset elsewhere"
        )
    foreign = [e for e in entries if e not in ours]
    if foreign:
        raise FileExistsError(
            f"refusing to overwrite the dataset {path}: it also holds files that are not the"
            f" dataset's: {', '.join(foreign)}. Move them out first"
        )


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
            f"dataset directory {path} already exists (pass overwrite=True to replace it)"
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
            "arrays": _array_records(tmp / DATA_DIR, data),
        }
        with open(tmp / META_FILE, "w") as f:
            json.dump(meta, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        if path.exists() or path.is_symlink():
            old = path.parent / f".{path.name}.old-{_writer_tag()}"
            os.replace(path, old)
            try:
                os.replace(tmp, path)
            except BaseException:
                os.replace(old, path)  # put the previous dataset back
                raise
            _remove(old)
        else:
            os.replace(tmp, path)
    except OSError as err:
        raise OSError(
            err.errno, f"cannot write the dataset {path}: {err.strerror or err}"
        ) from None
    finally:
        _remove(tmp)
    return path


# ---- loading


def _read_meta(path: Path) -> dict[str, Any]:
    if not path.is_dir():
        raise DatasetError(
            f"dataset directory {path} does not exist; generate it with "
            f"`python -m torchrl_jepa.data generate --task TASK --out {path}`"
        )
    meta_path = path / META_FILE
    if not meta_path.is_file() or not (path / DATA_DIR).is_dir():
        raise _error(path, f"the directory is incomplete (no {META_FILE} or {DATA_DIR}/)")
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise _error(path, f"{meta_path} is not readable JSON ({err})") from None
    if not isinstance(meta, dict):
        raise _error(path, f"{meta_path} does not hold a JSON object")
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        problem = f"format version {version!r}; this library reads version {FORMAT_VERSION}"
        raise DatasetFormatError(str(_error(path, problem, meta)), version)
    for field in ("num_frames", "num_trajectories", "frames_per_trajectory", "arrays"):
        if field not in meta:
            raise _error(path, f"{meta_path} lacks {field!r}", meta)
    return meta


def _open_array(
    path: Path, name: str, record: dict[str, Any], verify: str, meta: dict
) -> torch.Tensor:
    """Map one array read-only after checking it against its ``record``."""
    file = path / record["file"]
    if not file.is_file():
        raise _error(path, f"{file} is missing", meta)
    size = file.stat().st_size
    if size != record["bytes"]:
        raise _error(
            path,
            f"{file} holds {size} bytes, {META_FILE} recorded {record['bytes']} (truncated or"
            " replaced)",
            meta,
        )
    if verify != "size":
        key = "sha256" if verify == "full" else "sha256_sampled"
        if _digest(file, size, sampled=verify == "fast") != record[key]:
            raise _error(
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
        raise _error(
            path, f"{file} cannot be mapped as {record['dtype']} {record['shape']} ({err})", meta
        ) from None


def load_dataset(path: str | os.PathLike, verify: str = "fast") -> OfflineDataset:
    """Load a dataset written by :func:`save_dataset`, memory-mapped read-only (read lazily).

    Args:
        path: the dataset directory.
        verify: ``"size"`` checks every array's size, ``"fast"`` (default) also its SHA-256 over
            32 sampled blocks (whole arrays up to 2 MiB), ``"full"`` the SHA-256 of every byte.

    Raises:
        DatasetError: the directory is missing, incomplete, of another format version, or an
            array does not match ``meta.json``; the message names the file and the command that
            regenerates the dataset.
    """
    if verify not in VERIFY_MODES:
        raise ValueError(f"verify must be one of {VERIFY_MODES}, got {verify!r}")
    path = Path(path)
    meta = _read_meta(path)
    arrays = {}
    records = meta["arrays"]
    if not isinstance(records, dict):
        raise _error(path, f"{META_FILE} has a malformed integrity record: 'arrays' is no mapping")
    fields = {"file", "dtype", "shape", "bytes", "sha256", "sha256_sampled"}
    for name, record in records.items():
        if not isinstance(record, dict) or not fields <= record.keys():
            raise _error(path, f"{META_FILE} has a malformed integrity record {name!r}", meta)
        arrays[tuple(name.split("/"))] = _open_array(path, name, record, verify, meta)
    missing = [k for k in REQUIRED_KEYS if (k if isinstance(k, tuple) else (k,)) not in arrays]
    if missing:
        raise _error(path, f"it lacks the arrays {missing}", meta)
    frames = meta["num_frames"]
    wrong = [("/".join(k), list(t.shape)) for k, t in arrays.items() if t.shape[:1] != (frames,)]
    if wrong or frames != meta["num_trajectories"] * meta["frames_per_trajectory"]:
        raise _error(
            path,
            f"{META_FILE} says {frames} frames, the arrays hold {wrong or 'another count'}",
            meta,
        )
    data = TensorDict(batch_size=[frames])
    for key, tensor in arrays.items():
        data.set(key, tensor)
    return OfflineDataset(data, meta, path)


class OfflineDataset:
    """A loaded offline dataset.

    Attributes:
        data: flat TensorDict ``[num_frames]`` (memory-mapped): ``pixels`` uint8 [C, 64, 64],
            ``action`` float [A], ``episode``, ``step``, ``("next", "done")`` and task keys
            (``position``, ``layout``, ...).
        meta: the metadata dict (task, preset, seed, counts, statistics).
        path: the directory it was loaded from (None for in-memory datasets).
    """

    def __init__(self, data: TensorDict, meta: dict[str, Any], path: Path | None = None):
        self.data = data
        self.meta = meta
        self.path = path

    @property
    def num_trajectories(self) -> int:
        return int(self.meta["num_trajectories"])

    @property
    def frames_per_trajectory(self) -> int:
        return int(self.meta["frames_per_trajectory"])

    @property
    def task(self) -> str:
        return self.meta["task"]

    @property
    def preset(self) -> str:
        return self.meta["preset"]

    def trajectories(self) -> TensorDict:
        """The data viewed as ``[num_trajectories, frames_per_trajectory]``."""
        return self.data.reshape(self.num_trajectories, self.frames_per_trajectory)

    def replay_buffer(
        self,
        batch_size: int,
        slice_len: int = 17,
        prefetch: int | None = None,
        generator: torch.Generator | None = None,
    ) -> TensorDictReplayBuffer:
        """A read-only replay buffer that samples ``[batch_size, slice_len]`` windows.

        Each window is ``slice_len`` contiguous frames of one trajectory (``episode`` constant,
        ``step`` increasing by one), sampled uniformly with replacement by TorchRL's
        :class:`~torchrl.data.SliceSampler`.

        Args:
            batch_size: number of windows per sample.
            slice_len: frames per window (17 = 16 transitions, the paper's segments).
            prefetch: number of batches prepared in a background thread.
            generator: makes the sampling reproducible.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if not 2 <= slice_len <= self.frames_per_trajectory:
            raise ValueError(
                f"slice_len must lie in [2, {self.frames_per_trajectory}] (frames per trajectory), got {slice_len}"
            )
        sampler = SliceSampler(
            slice_len=slice_len,
            end_key=("next", "done"),
            cache_values=True,
            strict_length=True,
            output_layout="batch_time",
        )
        return TensorDictReplayBuffer(
            storage=FrameStorage(self.data),
            sampler=sampler,
            writer=ImmutableDatasetWriter(),
            batch_size=batch_size * slice_len,
            prefetch=prefetch,
            generator=generator,
        )

    def trajectory_goals(
        self,
        gamma: float,
        p_trajgoal: float = 0.625,
        p_futuregoal: float = 0.0,
        generator: torch.Generator | None = None,
        keys: tuple[str, ...] | None = None,
    ) -> TrajectoryGoals:
        """A :class:`~torchrl_jepa.data.goals.TrajectoryGoals` transform over this dataset, for
        ``replay_buffer(...).append_transform(...)``: one goal per frame from its own trajectory
        (geometric offsets of parameter ``1 - gamma`` with probability ``p_trajgoal``, uniform
        later frames with ``p_futuregoal``, random dataset frames otherwise). ``keys``: the
        frame keys a goal carries (the task's encoder inputs; None: ``pixels`` and, where the
        data has it, ``velocity``)."""
        if keys is None:
            keys = tuple(k for k in ("pixels", "velocity") if k in self.data.keys())
        return TrajectoryGoals(
            self.data,
            self.frames_per_trajectory,
            gamma,
            p_trajgoal=p_trajgoal,
            p_futuregoal=p_futuregoal,
            keys=keys,
            generator=generator,
        )

    @torch.no_grad()
    def encode_latents(
        self,
        encoder: nn.Module,
        *,
        bf16: bool = False,
        batch_size: int = 2048,
        proprio_key: str = "velocity",
        progress: bool = False,
    ) -> OfflineDataset:
        """The same trajectories with every frame encoded once by a frozen ``encoder``.

        For training phases whose encoder is frozen (the Sep predictor phase): sampling windows
        of ``latent`` instead of encoding ``pixels`` at every step gives the same latents (the
        encoder runs in eval mode) for a fraction of the cost. The replay buffer of the returned
        dataset samples the same windows as this one's for the same generator state.

        Args:
            encoder: ``encoder(pixels[, proprio]) -> [..., D]``, run in eval mode under
                ``torch.no_grad`` (its previous mode is restored).
            bf16: encode under bf16 autocast, as bf16 training does.
            batch_size: frames per encoder call.
            proprio_key: the key of the proprioceptive input, read when the encoder has
                ``proprio_dim > 0``.
            progress: show a progress bar.

        Returns:
            an in-memory :class:`OfflineDataset` with ``latent`` [num_frames, D] (the encoder's
            output dtype, on the CPU; frames are encoded on the encoder's device) and every key
            but ``pixels``.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        proprio = getattr(encoder, "proprio_dim", 0) > 0
        if proprio and proprio_key not in self.data.keys():
            raise KeyError(f"the encoder takes proprioception but the data has no {proprio_key!r}")
        device = module_device(encoder)
        modes = [(m, m.training) for m in encoder.modules()]
        encoder.eval()
        chunks = []
        try:
            num = self.data.batch_size[0]
            for start in tqdm(
                range(0, num, batch_size), desc="encode frames", disable=not progress
            ):
                frames = to_device(self.data[start : start + batch_size], device)
                args = (frames["pixels"],) + ((frames[proprio_key],) if proprio else ())
                with autocast(device, bf16):
                    chunks.append(encoder(*args).cpu())
        finally:
            for module, mode in modes:
                module.training = mode
        data = self.data.exclude("pixels").to_tensordict()
        data.set("latent", torch.cat(chunks))
        return OfflineDataset(data, dict(self.meta), None)

    def __repr__(self) -> str:
        return (
            f"OfflineDataset(task={self.meta.get('task')!r}, preset={self.meta.get('preset')!r}, "
            f"trajectories={self.num_trajectories}, frames={self.data.batch_size[0]}, path={self.path})"
        )
