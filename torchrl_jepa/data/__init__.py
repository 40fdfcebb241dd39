"""Offline trajectories: generators, the on-disk format and TorchRL replay buffers."""

from torchrl_jepa.data.collect import generate_wall_trajectories
from torchrl_jepa.data.dataset import (
    FORMAT_VERSION,
    DatasetError,
    OfflineDataset,
    load_dataset,
    save_dataset,
)
from torchrl_jepa.data.generate import PRESETS, generate_dataset

__all__ = [
    "FORMAT_VERSION",
    "PRESETS",
    "DatasetError",
    "OfflineDataset",
    "generate_dataset",
    "generate_wall_trajectories",
    "load_dataset",
    "save_dataset",
]
