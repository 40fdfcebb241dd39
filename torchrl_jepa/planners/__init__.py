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
from torchrl_jepa.planners.registry import PLANNERS, get_planner, register_planner

__all__ = [
    "MAZE",
    "PLANNERS",
    "PRESETS",
    "WALL_WB",
    "WALL_WS",
    "CEMPlanner",
    "MPCResult",
    "MPPIConfig",
    "MPPIPlanner",
    "evaluate",
    "get_config",
    "get_planner",
    "register_planner",
    "shift_plan",
]
