"""Offline trajectories generated in memory while training, instead of read from disk.

A :class:`TrajectoryStream` holds a ring of ``capacity`` trajectories; every ``refresh_every``
training steps, ``refresh`` new trajectories replace the oldest. It generates them in chunks of
``refresh`` trajectories: chunk ``k`` comes from ``generate(refresh, chunk_seed(seed, k))``, so
chunk ``k`` depends on ``(seed, k)`` only. At step ``s`` the ring holds chunks ``r .. r + S - 1``
(``r = s // refresh_every``, ``S = capacity // refresh``), chunk ``k`` in slot ``k % S``: what
the ring holds is a pure function of ``(seed, step)``. A resumed run therefore rebuilds the same
storage from the trainer's step alone (the checkpoint needs nothing more), generating only the
chunks held at that step.

The stream duck-types :class:`~torchrl_jepa.data.OfflineDataset`: ``data`` (the flat frames it
holds now, ``[capacity * F]``, trajectory-major: ``episode`` is the slot, ``step`` the frame),
``meta`` (the generator's metadata and statistics, for the chunks held), ``replay_buffer``,
``trajectory_goals`` and ``encode_latents`` (a :class:`LatentStream` that re-encodes only the
chunks that arrive). :meth:`TrajectoryStream.advance` moves it to a step; the
:class:`~torchrl_jepa.training.WindowSampler` calls it before every batch. New chunks are written in
place into the same tensors, so replay buffers, goal transforms and latent views built once keep
sampling the current contents (the episode boundaries never move); do not use a replay buffer
with ``prefetch`` on a stream (a background thread could read a chunk while it is written).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_jepa.data.dataset import OfflineDataset

__all__ = ["LatentStream", "TrajectoryStream", "chunk_seed", "stream_trajectories"]

#: ``generate(num_trajectories, seed) -> (data, meta)``: a flat TensorDict of whole trajectories
#: ``[num_trajectories * F]`` and its metadata (e.g. ``functools.partial(task.generate, ...)``)
Generate = Callable[[int, int], tuple[TensorDict, dict[str, Any]]]


def chunk_seed(seed: int, chunk: int) -> int:
    """The generation seed of chunk ``chunk`` of the stream of ``seed`` (63 bits, from
    ``numpy.random.SeedSequence([seed, chunk])``)."""
    state = np.random.SeedSequence([seed, chunk]).generate_state(1, np.uint64)[0]
    return int(state >> np.uint64(1))


def stream_trajectories(capacity: int, refresh: int, refresh_every: int, total_steps: int) -> int:
    """The distinct trajectories a run of ``total_steps`` steps sees: the first ``capacity``,
    plus ``refresh`` at each refresh (steps ``refresh_every, 2 * refresh_every, ...`` below
    ``total_steps``; none if ``refresh_every == 0``)."""
    refreshes = (max(total_steps, 1) - 1) // refresh_every if refresh_every else 0
    return capacity + refresh * refreshes


def _merge_meta(metas: list[dict[str, Any]]) -> dict[str, Any]:
    """One ``meta`` for equal-sized chunks: ``*_count`` values summed, other numbers that
    differ averaged (exact for means and fractions; the mean of standard deviations), the rest
    the first chunk's."""
    merged = dict(metas[0])
    for key, value in metas[0].items():
        values = [m.get(key) for m in metas]
        numbers = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if numbers and key.endswith("_count"):
            merged[key] = sum(values)
        elif numbers and any(v != value for v in values):
            merged[key] = float(sum(values) / len(values))
    return merged


class TrajectoryStream(OfflineDataset):
    """A ring of ``capacity`` generated trajectories, ``refresh`` of them replaced every
    ``refresh_every`` steps (see the module doc). Nothing is generated before the first
    :meth:`advance` (or read of ``data`` / ``meta``, which advances to step 0).

    Args:
        generate: ``generate(num_trajectories, seed) -> (data, meta)``, whole trajectories of a
            fixed length (the task's train layouts only: the stream holds what it returns).
        capacity: trajectories held, a multiple of ``refresh``.
        refresh: trajectories per chunk, replaced at each refresh (>= 2).
        refresh_every: training steps between refreshes (0: never; the first ``capacity``
            trajectories for the whole run).
        seed: the stream's seed (chunk ``k`` is generated with ``chunk_seed(seed, k)``).

    Example:
        >>> from functools import partial
        >>> from torchrl_jepa import get_task
        >>> task = get_task("wb", layout="random")
        >>> stream = TrajectoryStream(partial(task.generate, length=16, progress=False), 8, 4, 2)
        >>> rb = stream.replay_buffer(batch_size=4, slice_len=17)
        >>> stream.advance(2)  # step 2: chunk 0 replaced by chunk 2 (slot 0)
        [0]
        >>> rb.sample()["pixels"].shape
        torch.Size([4, 17, 2, 64, 64])
    """

    def __init__(
        self, generate: Generate, capacity: int, refresh: int, refresh_every: int, seed: int = 0
    ) -> None:
        if refresh < 2:
            raise ValueError(f"refresh must be >= 2 trajectories, got {refresh}")
        if capacity < refresh or capacity % refresh:
            raise ValueError(
                f"capacity must be a multiple of refresh ({refresh}) trajectories, got {capacity}"
            )
        if refresh_every < 0:
            raise ValueError(f"refresh_every must be >= 0 steps (0: never), got {refresh_every}")
        self.generate = generate
        self.capacity, self.refresh, self.refresh_every = capacity, refresh, refresh_every
        self.seed = seed
        self.path = None
        self.num_slots = capacity // refresh
        self.chunk_ids = [-1] * self.num_slots  # the chunk each slot holds (-1: none yet)
        self.step: int | None = None  # the step the ring stands at (None: not filled)
        self.generate_seconds = 0.0  # spent generating chunks
        self._data: TensorDict | None = None
        self._metas: list[dict[str, Any] | None] = [None] * self.num_slots
        self._frames = 0  # frames per trajectory, known from the first chunk

    # ---------------------------------------------------------------- the OfflineDataset view
    @property
    def data(self) -> TensorDict:
        """The flat frames held now, ``[capacity * F]`` (advances to step 0 if never moved)."""
        if self.step is None:
            self.advance(0)
        return self._data

    @property
    def meta(self) -> dict[str, Any]:
        """The generator's metadata of the chunks held (:func:`_merge_meta`: counts summed,
        statistics averaged), with the ring's counts and the stream's settings."""
        if self.step is None:
            self.advance(0)
        meta = _merge_meta(self._metas)
        frames = self.capacity * self._frames
        return {
            **meta,
            "num_trajectories": self.capacity,
            "num_frames": frames,
            "seed": self.seed,
            "source": "stream",
            "stream": {
                "capacity": self.capacity,
                "refresh": self.refresh,
                "refresh_every": self.refresh_every,
                "step": self.step,
                "chunks": list(self.chunk_ids),
            },
        }

    @property
    def num_trajectories(self) -> int:
        return self.capacity

    @property
    def frames_per_trajectory(self) -> int:
        if self.step is None:
            self.advance(0)
        return self._frames

    # ---------------------------------------------------------------- the ring
    def first_chunk(self, step: int) -> int:
        """The oldest chunk held at ``step`` (the ring holds it and the next ``S - 1``)."""
        if step < 0:
            raise ValueError(f"step must be >= 0, got {step}")
        return step // self.refresh_every if self.refresh_every else 0

    def trajectories_seen(self, total_steps: int) -> int:
        """The distinct trajectories of a run of ``total_steps`` steps."""
        return stream_trajectories(self.capacity, self.refresh, self.refresh_every, total_steps)

    def advance(self, step: int) -> list[int]:
        """Bring the ring to ``step``: generate the chunks held at ``step`` that it lacks (only
        the new ones; any step, forward or back). Returns the slots rewritten."""
        first = self.first_chunk(step)
        rewritten = []
        for chunk in range(first, first + self.num_slots):
            slot = chunk % self.num_slots
            if self.chunk_ids[slot] != chunk:
                self._write(slot, chunk)
                rewritten.append(slot)
        self.step = step
        return rewritten

    def slot_frames(self, slot: int) -> slice:
        """The flat frame range of ring slot ``slot``."""
        size = self.refresh * self._frames
        return slice(slot * size, (slot + 1) * size)

    def _write(self, slot: int, chunk: int) -> None:
        tic = time.perf_counter()
        data, meta = self.generate(self.refresh, chunk_seed(self.seed, chunk))
        if self._data is None:
            self._frames = int(meta["frames_per_trajectory"])
            self._data = data.apply(
                lambda x: x.new_zeros((self.capacity * self._frames, *x.shape[1:])),
                batch_size=[self.capacity * self._frames],
            )
        if data.batch_size != torch.Size([self.refresh * self._frames]):
            raise ValueError(
                f"generate returned {data.batch_size[0]} frames for {self.refresh} trajectories"
                f" of {self._frames} frames"
            )
        data["episode"] = data["episode"] + slot * self.refresh  # trajectory-major: slot order
        self._data[self.slot_frames(slot)] = data
        self._metas[slot] = meta
        self.chunk_ids[slot] = chunk
        self.generate_seconds += time.perf_counter() - tic

    # ---------------------------------------------------------------- frozen-encoder latents
    def encode_latents(
        self,
        encoder: nn.Module | Mapping[str, nn.Module],
        *,
        bf16: bool = False,
        batch_size: int = 2048,
        proprio_key: str = "velocity",
        progress: bool = False,
    ) -> LatentStream:
        """The stream's frames encoded by a frozen ``encoder`` (or a mapping ``{key: encoder}``
        of several; see :meth:`OfflineDataset.encode_latents`), as a :class:`LatentStream` whose
        :meth:`~LatentStream.advance` also encodes each chunk that arrives, and only those."""
        return LatentStream(
            self,
            encoder,
            bf16=bf16,
            batch_size=batch_size,
            proprio_key=proprio_key,
            progress=progress,
        )

    def __repr__(self) -> str:
        return (
            f"TrajectoryStream(capacity={self.capacity}, refresh={self.refresh},"
            f" refresh_every={self.refresh_every}, seed={self.seed}, step={self.step})"
        )


class LatentStream(OfflineDataset):
    """The frames of a :class:`TrajectoryStream` encoded once each by a frozen encoder:
    ``data`` holds ``latent`` [capacity * F, D] (for a mapping ``{key: encoder}``: each
    encoder's latents under its key) and every key but ``pixels``.

    Each slot is encoded on its own (batches aligned to the slot), so a slot's latents are the
    same whether it was encoded on arrival or all at once after a resume. :meth:`advance` moves
    the source stream and re-encodes the slots whose chunk changed.

    Args:
        source: the stream.
        encoder, bf16, batch_size, proprio_key, progress: as
            :meth:`OfflineDataset.encode_latents`.
    """

    def __init__(
        self,
        source: TrajectoryStream,
        encoder: nn.Module | Mapping[str, nn.Module],
        *,
        bf16: bool = False,
        batch_size: int = 2048,
        proprio_key: str = "velocity",
        progress: bool = False,
    ) -> None:
        self.source, self.encoder, self.path = source, encoder, None
        self._settings = {
            "bf16": bf16,
            "batch_size": batch_size,
            "proprio_key": proprio_key,
            "progress": progress,
        }
        self.chunk_ids = [-1] * source.num_slots
        self.encode_seconds = 0.0  # spent encoding chunks
        self.data: TensorDict | None = None
        self.advance(source.step or 0)

    @property
    def meta(self) -> dict[str, Any]:
        return self.source.meta

    @property
    def num_trajectories(self) -> int:
        return self.source.capacity

    @property
    def frames_per_trajectory(self) -> int:
        return self.source.frames_per_trajectory

    def advance(self, step: int) -> list[int]:
        """Move the source stream to ``step`` and encode the slots whose chunk is new here.
        Returns the slots encoded."""
        self.source.advance(step)
        stale = [s for s, c in enumerate(self.source.chunk_ids) if self.chunk_ids[s] != c]
        total = self.source.data.batch_size[0]
        tic = time.perf_counter()
        for slot in stale:
            frames = self.source.slot_frames(slot)
            view = OfflineDataset(self.source.data[frames], {}, None)
            encoded = view.encode_latents(self.encoder, **self._settings).data
            if self.data is None:
                self.data = encoded.apply(
                    lambda x: x.new_zeros((total, *x.shape[1:])), batch_size=[total]
                )
            self.data[frames] = encoded
            self.chunk_ids[slot] = self.source.chunk_ids[slot]
        self.encode_seconds += time.perf_counter() - tic
        return stale

    def __repr__(self) -> str:
        return f"LatentStream({self.source!r})"
