"""Environments that no task owns: the latent imagination env the planner runs on, and the
info-dict reader of the tasks' gymnasium envs. Each task's own simulator and envs live in its
folder (``torchrl_jepa.tasks.wall``, ``torchrl_jepa.tasks.maze``)."""

from torchrl_jepa.envs.info import goal_info_reader
from torchrl_jepa.envs.latent import LatentGoalEnv

__all__ = ["LatentGoalEnv", "goal_info_reader"]
