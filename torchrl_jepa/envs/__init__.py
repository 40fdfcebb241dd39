"""Environments: the Wall task (batched simulator, gymnasium and TorchRL envs), the PointMaze
task (gymnasium-robotics + MuJoCo) and the latent imagination env of the planner."""

import gymnasium

from torchrl_jepa.envs import maze, wall
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.envs.wall_env import WallBatchEnv, WallEnv, sample_tasks, wall_info_reader

_MUJOCO = ("MazeEnv", "maze_info_reader")  # from maze_env, imported on first use (MuJoCo)


def __getattr__(name: str):
    """``MazeEnv`` and ``maze_info_reader`` load MuJoCo only when first asked for."""
    if name in _MUJOCO:
        from torchrl_jepa.envs import maze_env

        return getattr(maze_env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


WALL_ENV_ID = "torchrl_jepa/Wall-v0"
MAZE_ENV_ID = "torchrl_jepa/PointMaze-v0"

if WALL_ENV_ID not in gymnasium.registry:
    gymnasium.register(WALL_ENV_ID, entry_point="torchrl_jepa.envs.wall_env:WallEnv")
if MAZE_ENV_ID not in gymnasium.registry:
    gymnasium.register(MAZE_ENV_ID, entry_point="torchrl_jepa.envs.maze_env:MazeEnv")

__all__ = [
    "MAZE_ENV_ID",
    "WALL_ENV_ID",
    "LatentGoalEnv",
    "MazeEnv",
    "WallBatchEnv",
    "WallEnv",
    "sample_tasks",
    "maze",
    "maze_info_reader",
    "wall",
    "wall_info_reader",
]
