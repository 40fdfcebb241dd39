"""MPPI (and CEM) planning on a learned world model, its settings (``config``) and closed-loop MPC
evaluation."""

from torchrl_jepa.planners.config import (
    PRESETS,
    CEMConfig,
    MPPIConfig,
    get_config,
    planner_defaults,
    register_preset,
)
from torchrl_jepa.planners.mpc import MPCResult, evaluate
from torchrl_jepa.planners.mppi import CEMPlanner, MPPIPlanner, colored_noise, shift_plan
from torchrl_jepa.planners.registry import PLANNERS, PlannerSpec, get_planner, register_planner

__all__ = [
    "PLANNERS",
    "PRESETS",
    "CEMConfig",
    "CEMPlanner",
    "MPCResult",
    "MPPIConfig",
    "MPPIPlanner",
    "PlannerSpec",
    "colored_noise",
    "evaluate",
    "get_config",
    "get_planner",
    "planner_defaults",
    "register_planner",
    "register_preset",
    "shift_plan",
]
