"""The PointMaze task (the paper's Maze; gymnasium-robotics + MuJoCo, the ``maze`` extra), in one
folder:

* :mod:`.layouts`: the 4x4 layouts, their cell graph, start/goal sampling (numpy only);
* :mod:`.env`: :class:`MazeEnv` (gymnasium, ``torchrl_jepa/PointMaze-v0``; target-velocity
  control, top-down frames) and :class:`MazeBatchEnv` (TorchRL, one MuJoCo env per episode);
* :mod:`.collect`: the offline trajectories (MuJoCo renders in worker processes);
* :mod:`.task`: :class:`MazeTask`, its factory and its MPPI preset;
* :mod:`.oracles`: the planning ladder's truth (free-space dynamics with sliding walls, the path
  through the doorways);
* :mod:`.plots`: episodes over their layouts (matplotlib, imported on use).

Importing this package loads neither MuJoCo nor gymnasium-robotics: :mod:`.env` does, when an env
is first built (``MazeEnv`` and ``maze_info_reader`` here are imported on first use).
"""

import gymnasium

from torchrl_jepa.tasks.maze import layouts
from torchrl_jepa.tasks.maze.task import MAZE, MazeTask, maze_task

MAZE_ENV_ID = "torchrl_jepa/PointMaze-v0"

if MAZE_ENV_ID not in gymnasium.registry:
    gymnasium.register(MAZE_ENV_ID, entry_point="torchrl_jepa.tasks.maze.env:MazeEnv")

_MUJOCO = ("MazeBatchEnv", "MazeEnv", "maze_info_reader")  # from .env, imported on first use


def __getattr__(name: str):
    """``MazeEnv``, ``MazeBatchEnv`` and ``maze_info_reader`` load MuJoCo when first asked for."""
    if name in _MUJOCO:
        from torchrl_jepa.tasks.maze import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "MAZE",
    "MAZE_ENV_ID",
    "MazeBatchEnv",
    "MazeEnv",
    "MazeTask",
    "layouts",
    "maze_info_reader",
    "maze_task",
]
