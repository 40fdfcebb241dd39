"""Offline trajectories: the on-disk format, safe writes and TorchRL replay buffers. Each task
generates its own (``torchrl_jepa.tasks.<task>.collect``); the training windows are
:class:`torchrl_jepa.training.WindowSampler`."""

from torchrl_jepa.data.dataset import OfflineDataset, load_dataset
from torchrl_jepa.data.format import (
    FORMAT_VERSION,
    VERIFY_MODES,
    DatasetError,
    DatasetFormatError,
    DatasetSettingsError,
    regenerate_command,
)
from torchrl_jepa.data.goals import TrajectoryGoals
from torchrl_jepa.data.storage import FrameStorage, gather
from torchrl_jepa.data.stream import LatentStream, TrajectoryStream, stream_trajectories
from torchrl_jepa.data.writing import (
    check_free_space,
    check_replaceable,
    check_writable,
    remove_stale_writes,
    save_dataset,
)

__all__ = [
    "FORMAT_VERSION",
    "VERIFY_MODES",
    "DatasetError",
    "DatasetFormatError",
    "DatasetSettingsError",
    "FrameStorage",
    "LatentStream",
    "OfflineDataset",
    "TrajectoryGoals",
    "TrajectoryStream",
    "check_free_space",
    "check_replaceable",
    "check_writable",
    "gather",
    "load_dataset",
    "regenerate_command",
    "remove_stale_writes",
    "save_dataset",
    "stream_trajectories",
]
