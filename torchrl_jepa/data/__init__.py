"""Offline trajectories: generators, the on-disk format and TorchRL replay buffers."""

from torchrl_jepa.data.collect import generate_wall_trajectories
from torchrl_jepa.data.dataset import (
    FORMAT_VERSION,
    DatasetError,
    OfflineDataset,
    load_dataset,
    save_dataset,
)

__all__ = [
    "FORMAT_VERSION",
    "DatasetError",
    "OfflineDataset",
    "generate_wall_trajectories",
    "load_dataset",
    "save_dataset",
]
