"""On-disk offline datasets: a memory-mapped TensorDict plus a small metadata file.

Layout of a dataset directory (TorchRL's offline-dataset style, e.g. ``MinariExperienceReplay``)::

    DIR/
      meta.json   # format version, task, preset, seed, counts, realised statistics
      data/       # TensorDict.memmap of the flat [num_frames] frames (uint8 pixels)

Writing goes to a hidden temporary directory that is renamed into place only once complete, so an
interrupted write never leaves a loadable dataset behind.
"""

from __future__ import annotations

import json
import os
import shutil
import uuid
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import ImmutableDatasetWriter, SliceSampler, TensorDictReplayBuffer, TensorStorage
from tqdm.auto import tqdm

from torchrl_jepa.data.goals import TrajectoryGoals

FORMAT_VERSION = 1
META_FILE = "meta.json"
DATA_DIR = "data"
REQUIRED_KEYS = ("pixels", "action", "episode", "step", ("next", "done"))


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
    """A dataset directory is missing, incomplete or of another format."""


def save_dataset(
    data: TensorDict, meta: dict[str, Any], path: str | os.PathLike, overwrite: bool = False
) -> Path:
    """Write ``data`` (flat ``[num_frames]``) and ``meta`` to ``path`` atomically.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(
            f"dataset directory {path} already exists (pass overwrite=True to replace it)"
        )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{uuid.uuid4().hex[:8]}"
    try:
        data.memmap(tmp / DATA_DIR)
        meta = {"format_version": FORMAT_VERSION, **meta}
        with open(tmp / META_FILE, "w") as f:
            json.dump(meta, f, indent=2, sort_keys=True)
            f.flush()
            os.fsync(f.fileno())
        if path.exists():
            old = path.parent / f".{path.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path


def load_dataset(path: str | os.PathLike) -> OfflineDataset:
    """Load a dataset written by :func:`save_dataset` (memory-mapped, read lazily).

    Raises:
        DatasetError: the directory is missing, incomplete or of another format version.
    """
    path = Path(path)
    if not path.is_dir():
        raise DatasetError(
            f"dataset directory {path} does not exist; generate it with "
            f"`python -m torchrl_jepa.data generate --out {path} ...`"
        )
    meta_path = path / META_FILE
    if not meta_path.is_file() or not (path / DATA_DIR).is_dir():
        raise DatasetError(
            f"dataset directory {path} is incomplete (no {META_FILE} or {DATA_DIR}/)"
        )
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as err:
        raise DatasetError(f"{meta_path} is not valid JSON: {err}") from err
    version = meta.get("format_version")
    if version != FORMAT_VERSION:
        raise DatasetError(
            f"dataset {path} has format version {version!r}; this library reads version {FORMAT_VERSION}"
        )
    data = TensorDict.load_memmap(path / DATA_DIR)
    missing = [k for k in REQUIRED_KEYS if k not in data.keys(include_nested=True)]
    if missing:
        raise DatasetError(f"dataset {path} lacks the keys {missing}")
    if data.batch_size[0] != meta.get("num_frames"):
        raise DatasetError(
            f"dataset {path} holds {data.batch_size[0]} frames, its metadata says {meta.get('num_frames')}"
        )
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
            storage=TensorStorage(self.data),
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
    ) -> TrajectoryGoals:
        """A :class:`~torchrl_jepa.data.goals.TrajectoryGoals` transform over this dataset, for
        ``replay_buffer(...).append_transform(...)``: one goal per frame from its own trajectory
        (geometric offsets of parameter ``1 - gamma`` with probability ``p_trajgoal``, uniform
        later frames with ``p_futuregoal``, random dataset frames otherwise)."""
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
            output dtype) and every key but ``pixels``.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        proprio = getattr(encoder, "proprio_dim", 0) > 0
        if proprio and proprio_key not in self.data.keys():
            raise KeyError(f"the encoder takes proprioception but the data has no {proprio_key!r}")
        modes = [(m, m.training) for m in encoder.modules()]
        encoder.eval()
        chunks = []
        try:
            num = self.data.batch_size[0]
            for start in tqdm(
                range(0, num, batch_size), desc="encode frames", disable=not progress
            ):
                frames = self.data[start : start + batch_size]
                args = (frames["pixels"],) + ((frames[proprio_key],) if proprio else ())
                with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
                    chunks.append(encoder(*args))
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
