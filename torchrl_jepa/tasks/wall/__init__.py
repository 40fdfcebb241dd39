"""The Wall task (the paper's WS and WB), in one folder:

* :mod:`.sim`: the batched torch simulator (layouts and layout pools, collisions, rasterizer,
  geodesics);
* :mod:`.env`: :class:`WallEnv` (gymnasium, ``torchrl_jepa/Wall-v0``) and :class:`WallBatchEnv`
  (TorchRL, batch ``[B]``);
* :mod:`.collect`: the offline trajectories (heading random walks, a door-anchored crossing half);
* :mod:`.task`: :class:`WallTask`, its factory and its MPPI presets;
* :mod:`.oracles`: the planning ladder's truth (state read-back, true dynamics, geodesics);
* :mod:`.particles`: the same on noise particles, the expected cost of a noisy Wall;
* :mod:`.quality`: value quality, −V against the geodesic (and the expected value);
* :mod:`.plots`: episodes over their layouts, the value landscape (matplotlib, imported on use).
"""

import gymnasium

from torchrl_jepa.tasks.wall import sim
from torchrl_jepa.tasks.wall.env import WallBatchEnv, WallEnv, sample_tasks, wall_info_reader
from torchrl_jepa.tasks.wall.quality import wall_value_quality
from torchrl_jepa.tasks.wall.task import WALL_WB, WALL_WS, WallTask, wall_task

WALL_ENV_ID = "torchrl_jepa/Wall-v0"

if WALL_ENV_ID not in gymnasium.registry:
    gymnasium.register(WALL_ENV_ID, entry_point="torchrl_jepa.tasks.wall.env:WallEnv")

__all__ = [
    "WALL_ENV_ID",
    "WALL_WB",
    "WALL_WS",
    "WallBatchEnv",
    "WallEnv",
    "WallTask",
    "sample_tasks",
    "sim",
    "wall_info_reader",
    "wall_task",
    "wall_value_quality",
]
