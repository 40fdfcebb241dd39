"""The planning ladder's oracles (``recipes/diagnose_planning.py``): what a task hands the ladder
(:class:`Oracles`, from :meth:`~torchrl_jepa.tasks.Task.planning_oracles`) and the optimal
discounted value of the reaching cost its oracle costs share.

Each oracle replaces one learned part of the planner's loop by the truth (an oracle encoder that
reads the state back from the frame, the true dynamics, the true shortest-path cost, its
discounted value, the learned distance on true states), so that the success drops between rungs
say what holds success back. The tasks' own oracles: ``torchrl_jepa.tasks.wall.oracles``,
``torchrl_jepa.tasks.maze.oracles``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import nn


@dataclass
class Oracles:
    """The truth that replaces the learned parts of one task's loop, row by row."""

    read_state: Callable  # the oracle encoder: observation -> true-state latent
    dynamics: nn.Module  # true dynamics on those latents
    state_dim: int
    geodesic: nn.Module  # (a) the true shortest-path cost
    discounted: nn.Module  # (b) the optimal discounted value of the run's γ
    table: nn.Module  # (c) the learned distance on true states (has a ``grid_step``)
    table_error: dict[str, float]  # the table against exact encodings
    units: str  # of positions and distances


def check_discount(gamma: float, step_length: float) -> tuple[float, float]:
    """``(gamma, step_length)`` as floats, after checking ``0 < gamma < 1`` and ``step_length > 0``."""
    if not 0 < gamma < 1:
        raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
    if step_length <= 0:
        raise ValueError(f"step_length must be > 0, got {step_length}")
    return float(gamma), float(step_length)


def discounted_cost(distance: torch.Tensor, gamma: float, step_length: float) -> torch.Tensor:
    """``-V*(s, g) = (1 - γ^(d/ℓ)) / (1 - γ)``: the optimal discounted value of the reaching cost
    ``1[s ≠ g]`` when the goal is ``d/ℓ`` steps away (``distance`` d, ``step_length`` ℓ)."""
    return (1 - gamma ** (distance / step_length)) / (1 - gamma)
