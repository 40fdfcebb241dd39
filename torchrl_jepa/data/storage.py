"""Reading sampled frames out of a flat dataset fast.

Advanced indexing (``pixels[index]``) gathers a window batch of uint8 frames element by element:
64 x 17 WB frames (8.9 MB) take ~30 ms on one CPU thread, longer than a GPU training step.
``index_select`` copies whole rows and gives the same tensor ~20x faster
(``benchmarks/bench_window_sampling.py``).
"""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase, is_tensor_collection
from torchrl.data import TensorStorage

__all__ = ["FrameStorage", "gather"]


def gather(data: TensorDictBase, index: torch.Tensor) -> TensorDictBase:
    """``data[index]`` for an integer ``index`` of any shape (``[*S]`` -> batch ``[*S]``), with
    ``index_select`` on every leaf (negative indices count from the end, as in indexing)."""
    if index.dtype not in (torch.int64, torch.int32) or index.ndim == 0:
        return data[index]
    flat = index.reshape(-1).to(torch.int64)
    flat = torch.where(flat < 0, flat + data.batch_size[0], flat)
    shape = index.shape
    return data.apply(
        lambda x: x.index_select(0, flat).unflatten(0, shape),
        batch_size=shape,
        call_on_nested=False,
    )


class FrameStorage(TensorStorage):
    """A :class:`~torchrl.data.TensorStorage` whose ``get`` gathers integer indices with
    :func:`gather` (what a sampler such as :class:`~torchrl.data.SliceSampler` returns); other
    indices (slices, masks, ints) go through ``TensorStorage.get``."""

    def get(self, index: Any) -> Any:
        if isinstance(index, tuple) and len(index) == 1:
            index = index[0]
        if (
            isinstance(index, torch.Tensor)
            and self._is_full
            and is_tensor_collection(self._storage)
        ):
            return gather(self._storage, index)  # which leaves non-integer indices to indexing
        return super().get(index)
