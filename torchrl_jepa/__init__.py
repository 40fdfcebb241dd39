"""torchrl-jepa: TorchRL components for planning with value-guided JEPA world models.

The public API, one import away::

    from torchrl_jepa import ValueDistanceLoss, MPPIPlanner, LatentGoalEnv, get_task
"""

from torchrl_jepa.approaches import ALL_APPROACHES, Approach, get_approach
from torchrl_jepa.data import DatasetError, OfflineDataset, load_dataset, save_dataset
from torchrl_jepa.envs import LatentGoalEnv
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.models import (
    IQE,
    EuclideanDistance,
    MappedDistance,
    Predictor,
    SquaredDistance,
    StateEncoder,
    make_distance,
    make_encoder,
)
from torchrl_jepa.objectives import (
    ContrastiveLoss,
    InverseDynamicsLoss,
    JEPAPredictionLoss,
    LatentMapLoss,
    RegressiveLoss,
    ValueDistanceLoss,
    VCRegLoss,
)
from torchrl_jepa.planners import CEMPlanner, MPCResult, MPPIConfig, MPPIPlanner, evaluate
from torchrl_jepa.tasks import TASKS, MazeTask, Problems, Task, WallTask, get_task, register_task
from torchrl_jepa.tasks.wall import WallBatchEnv, WallEnv
from torchrl_jepa.training import TrainConfig, WindowSampler, WorldModelTrainer


def __getattr__(name: str):
    """``MazeEnv`` loads MuJoCo (the ``maze`` extra) only when first asked for."""
    if name == "MazeEnv":
        from torchrl_jepa.tasks.maze.env import MazeEnv

        return MazeEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "ALL_APPROACHES",
    "IQE",
    "TASKS",
    "Approach",
    "ContrastiveLoss",
    "DatasetError",
    "EuclideanDistance",
    "InverseDynamicsLoss",
    "JEPAPredictionLoss",
    "LatentGoalEnv",
    "LatentMapLoss",
    "MPCResult",
    "MPPIConfig",
    "MPPIPlanner",
    "CEMPlanner",
    "MappedDistance",
    "MazeEnv",
    "MazeTask",
    "OfflineDataset",
    "Predictor",
    "Problems",
    "RegressiveLoss",
    "SquaredDistance",
    "StateEncoder",
    "Task",
    "TrainConfig",
    "VCRegLoss",
    "ValueDistanceLoss",
    "WallBatchEnv",
    "WallEnv",
    "WallTask",
    "WindowSampler",
    "WorldModelTrainer",
    "evaluate",
    "generate_dataset",
    "get_approach",
    "get_task",
    "load_dataset",
    "make_distance",
    "make_encoder",
    "register_task",
    "save_dataset",
]
