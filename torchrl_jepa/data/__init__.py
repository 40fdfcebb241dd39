"""Offline trajectories: generators, the on-disk format and TorchRL replay buffers."""

from torchrl_jepa.data.collect import generate_wall_trajectories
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
from torchrl_jepa.data.windows import WindowSampler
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
    "WindowSampler",
    "check_free_space",
    "check_replaceable",
    "check_writable",
    "gather",
    "generate_wall_trajectories",
    "load_dataset",
    "regenerate_command",
    "remove_stale_writes",
    "save_dataset",
    "stream_trajectories",
]
