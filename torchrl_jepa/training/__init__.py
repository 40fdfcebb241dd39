"""Training a JEPA world model with one of the paper's approaches (a small offline loop).

- :mod:`~torchrl_jepa.training.config`: :class:`TrainConfig` and the learning-rate schedule;
- :mod:`~torchrl_jepa.training.losses`: an approach's loss modules, from the encoder-loss registry
  (:mod:`torchrl_jepa.objectives.registry`);
- :mod:`~torchrl_jepa.training.phases`: an approach's phases (Sep, joint, two-level);
- :mod:`~torchrl_jepa.training.optim`: a phase's optimiser, schedule and target updaters;
- :mod:`~torchrl_jepa.training.trainer`: :class:`WorldModelTrainer`, the step and checkpoints.
- :mod:`~torchrl_jepa.training.windows`: :class:`WindowSampler`, the batches of frame or latent
  windows.
"""

from torchrl_jepa.objectives.registry import (
    ENCODER_LOSSES,
    GOALS,
    EncoderLoss,
    register_encoder_loss,
)
from torchrl_jepa.training.config import (
    SCHEDULES,
    LossConfigs,
    OptimConfig,
    OptimizerSettings,
    TrainConfig,
    lr_factor,
)
from torchrl_jepa.training.losses import encoder_losses
from torchrl_jepa.training.optim import make_optimizer
from torchrl_jepa.training.phases import Phase, build_phases, predictor_updates
from torchrl_jepa.training.trainer import WorldModelTrainer
from torchrl_jepa.training.windows import WindowSampler

__all__ = [
    "ENCODER_LOSSES",
    "GOALS",
    "SCHEDULES",
    "EncoderLoss",
    "LossConfigs",
    "OptimConfig",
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
    "register_encoder_loss",
]
