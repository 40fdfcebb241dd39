"""Reading a goal-reaching gymnasium env's info dict into TorchRL (``GymEnv``)."""

from __future__ import annotations

import torch
from torchrl.data import Binary, Composite, Unbounded


def goal_info_reader():
    """An info-dict reader that exposes ``position``, ``goal_position`` and ``is_success``.

    Example:
        >>> from torchrl.envs import GymEnv
        >>> env = GymEnv("torchrl_jepa/Wall-v0", preset="ws")
        >>> env = env.set_info_dict_reader(goal_info_reader())
    """
    from torchrl.envs.libs.gym import default_info_dict_reader

    spec = Composite(
        position=Unbounded((2,)),
        goal_position=Unbounded((2,)),
        is_success=Binary(shape=(), dtype=torch.bool),
    )
    return default_info_dict_reader(list(spec.keys()), spec=spec)
