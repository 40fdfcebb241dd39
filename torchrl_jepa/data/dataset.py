"""Loading an offline dataset (memory-mapped, read-only) and what it offers: TorchRL replay
buffers of windows, trajectory goals and cached latents.

Loading never writes: every array is mapped read-only (copy-on-write) after its size, and by
default a sample of its content, is checked against ``meta.json`` (see
:mod:`torchrl_jepa.data.format`); ``verify="full"`` hashes every byte. Writing is
:func:`~torchrl_jepa.data.writing.save_dataset`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import ImmutableDatasetWriter, SliceSampler, TensorDictReplayBuffer
from tqdm.auto import tqdm

from torchrl_jepa.data.format import (
    FORMAT_VERSION,
    META_FILE,
    REQUIRED_KEYS,
    VERIFY_MODES,
    DatasetError,
    DatasetFormatError,
    DatasetSettingsError,
    dataset_error,
    open_array,
    read_meta,
    regenerate_command,
    trajectory_fields,
)
from torchrl_jepa.data.goals import TrajectoryGoals
from torchrl_jepa.data.storage import FrameStorage
from torchrl_jepa.data.writing import (
    check_free_space,
    check_replaceable,
    check_writable,
    dataset_bytes,
    remove_stale_writes,
    save_dataset,
)
from torchrl_jepa.device import autocast, module_device, to_device

__all__ = [  # the format's and the writer's names stay importable from here
    "FORMAT_VERSION",
    "VERIFY_MODES",
    "DatasetError",
    "DatasetFormatError",
    "DatasetSettingsError",
    "OfflineDataset",
    "check_free_space",
    "check_replaceable",
    "check_writable",
    "dataset_bytes",
    "load_dataset",
    "regenerate_command",
    "remove_stale_writes",
    "save_dataset",
    "trajectory_fields",
]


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
    meta = read_meta(path)
    arrays = {}
    records = meta["arrays"]
    if not isinstance(records, dict):
        raise dataset_error(
            path, f"{META_FILE} has a malformed integrity record: 'arrays' is no mapping"
        )
    fields = {"file", "dtype", "shape", "bytes", "sha256", "sha256_sampled"}
    for name, record in records.items():
        if not isinstance(record, dict) or not fields <= record.keys():
            raise dataset_error(
                path, f"{META_FILE} has a malformed integrity record {name!r}", meta
            )
        arrays[tuple(name.split("/"))] = open_array(path, name, record, verify, meta)
    missing = [k for k in REQUIRED_KEYS if (k if isinstance(k, tuple) else (k,)) not in arrays]
    if missing:
        raise dataset_error(path, f"it lacks the arrays {missing}", meta)
    frames = meta["num_frames"]
    wrong = [("/".join(k), list(t.shape)) for k, t in arrays.items() if t.shape[:1] != (frames,)]
    if wrong or frames != meta["num_trajectories"] * meta["frames_per_trajectory"]:
        raise dataset_error(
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
        layout_key: str | None = None,
    ) -> TrajectoryGoals:
        """A :class:`~torchrl_jepa.data.goals.TrajectoryGoals` transform over this dataset, for
        ``replay_buffer(...).append_transform(...)``: one goal per frame from its own trajectory
        (geometric offsets of parameter ``1 - gamma`` with probability ``p_trajgoal``, uniform
        later frames with ``p_futuregoal``, random dataset frames otherwise). ``keys``: the
        frame keys a goal carries (the task's encoder inputs; None: ``pixels`` and, where the
        data has it, ``velocity``); ``layout_key``: random goals from the state's own layout
        (the task's :attr:`~torchrl_jepa.tasks.Task.layout_key`; None: from the whole dataset)."""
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
            layout_key=layout_key,
        )

    @torch.no_grad()
    def encode_latents(
        self,
        encoder: nn.Module | Mapping[str, nn.Module],
        *,
        bf16: bool = False,
        batch_size: int = 2048,
        proprio_key: str = "velocity",
        progress: bool = False,
    ) -> OfflineDataset:
        """The same trajectories with every frame encoded once by a frozen ``encoder``.

        For training phases whose encoders are frozen (the Sep predictor phase, two-level's map
        phase): sampling windows of latents instead of encoding ``pixels`` at every step gives
        the same latents (the encoders run in eval mode) for a fraction of the cost. The replay
        buffer of the returned dataset samples the same windows as this one's for the same
        generator state.

        Args:
            encoder: ``encoder(pixels[, proprio]) -> [..., D]``, run in eval mode under
                ``torch.no_grad`` (its previous mode is restored); or a mapping ``{key:
                encoder}`` of several, each batch of frames read once for all of them.
            bf16: encode under bf16 autocast, as bf16 training does.
            batch_size: frames per encoder call.
            proprio_key: the key of the proprioceptive input, read for encoders with
                ``proprio_dim > 0``.
            progress: show a progress bar.

        Returns:
            an in-memory :class:`OfflineDataset` with ``latent`` [num_frames, D] (for a mapping:
            each encoder's latents under its key; the encoders' output dtype, on the CPU; frames
            are encoded on each encoder's device) and every key but ``pixels``.
        """
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        encoders = {"latent": encoder} if isinstance(encoder, nn.Module) else dict(encoder)
        if not encoders:
            raise ValueError("encode_latents needs at least one encoder")
        taken = [k for k in encoders if k in self.data.keys()]
        if taken:
            raise ValueError(f"latent keys {taken} are keys of the data already")
        proprio = {k: getattr(m, "proprio_dim", 0) > 0 for k, m in encoders.items()}
        if any(proprio.values()) and proprio_key not in self.data.keys():
            raise KeyError(f"the encoder takes proprioception but the data has no {proprio_key!r}")
        devices = {k: module_device(m) for k, m in encoders.items()}
        modes = [(m, m.training) for e in encoders.values() for m in e.modules()]
        for e in encoders.values():
            e.eval()
        chunks: dict[str, list[torch.Tensor]] = {k: [] for k in encoders}
        try:
            num = self.data.batch_size[0]
            for start in tqdm(
                range(0, num, batch_size), desc="encode frames", disable=not progress
            ):
                batch, moved = self.data[start : start + batch_size], {}
                for key, module in encoders.items():
                    device = devices[key]
                    if device not in moved:  # the frames read (and moved) once per device
                        moved[device] = to_device(batch, device)
                    frames = moved[device]
                    args = (frames["pixels"],) + ((frames[proprio_key],) if proprio[key] else ())
                    with autocast(device, bf16):
                        chunks[key].append(module(*args).cpu())
        finally:
            for module, mode in modes:
                module.training = mode
        data = self.data.exclude("pixels").to_tensordict()
        for key, parts in chunks.items():
            data.set(key, torch.cat(parts))
        return OfflineDataset(data, dict(self.meta), None)

    def __repr__(self) -> str:
        return (
            f"OfflineDataset(task={self.meta.get('task')!r}, preset={self.meta.get('preset')!r}, "
            f"trajectories={self.num_trajectories}, frames={self.data.batch_size[0]}, path={self.path})"
        )
