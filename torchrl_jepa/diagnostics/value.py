"""The optimal discounted value of the reaching cost, shared by the tasks' oracle costs."""

from __future__ import annotations

import torch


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
