"""Offline trajectories: generators, the on-disk format and TorchRL replay buffers."""

from torchrl_jepa.data.collect import generate_wall_trajectories
from torchrl_jepa.data.dataset import (
    FORMAT_VERSION,
    DatasetError,
    OfflineDataset,
    load_dataset,
    save_dataset,
)
from torchrl_jepa.data.goals import TrajectoryGoals

__all__ = [
    "FORMAT_VERSION",
    "DatasetError",
    "OfflineDataset",
    "TrajectoryGoals",
    "generate_wall_trajectories",
    "load_dataset",
    "save_dataset",
]
