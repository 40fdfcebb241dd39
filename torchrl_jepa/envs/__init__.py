"""Environments: the Wall task (batched simulator, gymnasium and TorchRL envs) and the latent
imagination env of the planner."""

import gymnasium

from torchrl_jepa.envs import wall
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.envs.wall_env import WallBatchEnv, WallEnv, sample_tasks, wall_info_reader

WALL_ENV_ID = "torchrl_jepa/Wall-v0"

if WALL_ENV_ID not in gymnasium.registry:
    gymnasium.register(WALL_ENV_ID, entry_point="torchrl_jepa.envs.wall_env:WallEnv")

__all__ = [
    "WALL_ENV_ID",
    "LatentGoalEnv",
    "WallBatchEnv",
    "WallEnv",
    "sample_tasks",
    "wall",
    "wall_info_reader",
]
