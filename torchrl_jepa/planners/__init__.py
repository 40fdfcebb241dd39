"""MPPI (and CEM) planning on a learned world model and closed-loop MPC evaluation."""

from torchrl_jepa.planners.mpc import MPCResult, evaluate
from torchrl_jepa.planners.mppi import (
    MAZE,
    PRESETS,
    WALL_WB,
    WALL_WS,
    CEMPlanner,
    MPPIConfig,
    MPPIPlanner,
    get_config,
    shift_plan,
)

__all__ = [
    "MAZE",
    "PRESETS",
    "WALL_WB",
    "WALL_WS",
    "CEMPlanner",
    "MPCResult",
    "MPPIConfig",
    "MPPIPlanner",
    "evaluate",
    "get_config",
    "shift_plan",
]
