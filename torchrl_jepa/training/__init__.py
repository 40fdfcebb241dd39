"""Training a JEPA world model with one of the paper's approaches (a small offline loop).

- :mod:`~torchrl_jepa.training.config`: :class:`TrainConfig` and the learning-rate schedule;
- :mod:`~torchrl_jepa.training.losses`: the loss registry (an approach's loss names -> modules);
- :mod:`~torchrl_jepa.training.phases`: an approach's phases (Sep, joint, two-level);
- :mod:`~torchrl_jepa.training.optim`: a phase's optimiser, schedule and target updaters;
- :mod:`~torchrl_jepa.training.trainer`: :class:`WorldModelTrainer`, the step and checkpoints.

The window sampler lives in :mod:`torchrl_jepa.data.windows` (re-exported here).
"""

from torchrl_jepa.data.windows import WindowSampler
from torchrl_jepa.training.config import (
    GOALS,
    SCHEDULES,
    VALUE_DEFAULTS,
    OptimizerSettings,
    TrainConfig,
    lr_factor,
)
from torchrl_jepa.training.losses import ENCODER_LOSSES, LossSpec, encoder_losses
from torchrl_jepa.training.optim import make_optimizer
from torchrl_jepa.training.phases import Phase, build_phases, predictor_updates
from torchrl_jepa.training.trainer import WorldModelTrainer

__all__ = [
    "ENCODER_LOSSES",
    "GOALS",
    "SCHEDULES",
    "VALUE_DEFAULTS",
    "LossSpec",
    "OptimizerSettings",
    "Phase",
    "TrainConfig",
    "WindowSampler",
    "WorldModelTrainer",
    "build_phases",
    "encoder_losses",
    "lr_factor",
    "make_optimizer",
    "predictor_updates",
]
