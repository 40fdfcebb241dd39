"""Environments: the Wall task (batched torch simulator, gymnasium and TorchRL envs)."""

import gymnasium

from torchrl_jepa.envs import wall
from torchrl_jepa.envs.wall_env import WallBatchEnv, WallEnv, sample_tasks, wall_info_reader

WALL_ENV_ID = "torchrl_jepa/Wall-v0"

if WALL_ENV_ID not in gymnasium.registry:
    gymnasium.register(WALL_ENV_ID, entry_point="torchrl_jepa.envs.wall_env:WallEnv")

__all__ = ["WALL_ENV_ID", "WallBatchEnv", "WallEnv", "sample_tasks", "wall", "wall_info_reader"]
