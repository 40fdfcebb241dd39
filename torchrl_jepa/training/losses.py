"""The loss modules a phase trains: the approach's encoder losses, built from their
:data:`~torchrl_jepa.objectives.registry.ENCODER_LOSSES` entries with their ``train.loss``
blocks, each with the τ of its target network; and L_pred.

Adding an encoder loss is one :func:`~torchrl_jepa.objectives.registry.register_encoder_loss`
call (its name, settings and factory); nothing here changes.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from torch import nn
from torchrl.objectives import LossModule

from torchrl_jepa.objectives import JEPAPredictionLoss
from torchrl_jepa.objectives.registry import ENCODER_LOSSES, LossContext
from torchrl_jepa.training.config import TrainConfig

if TYPE_CHECKING:
    from torchrl_jepa.approaches import Approach


def encoder_losses(
    config: TrainConfig, approach: Approach, encoder: nn.Module, distance: nn.Module | None
) -> dict[str, tuple[LossModule, float]]:
    """``{name: (loss, target τ)}`` of the approach's encoder losses on ``encoder`` (and those
    that join every approach, e.g. ``idm`` with ``train.loss.idm.coeff`` > 0), in the
    registry's order."""
    context = LossContext(approach, encoder, distance)
    out = {}
    for name, spec in ENCODER_LOSSES.items():
        settings = config.loss[name]
        if name in approach.encoder_losses or spec.joins(settings):
            out[name] = (spec.build(settings, context), spec.target_tau(settings))
    return out


def prediction_loss(
    config: TrainConfig,
    encoder: nn.Module,
    predictor: nn.Module,
    target: str,
    train_encoder: bool = True,
    distance: nn.Module | None = None,
) -> tuple[LossModule, float]:
    """L_pred (``target``: ``"online"``, ``"ema"`` or ``"detach"``) and its target τ; with
    ``distance``, its ``train.loss.prediction.distance_coeff`` term on it."""
    settings = config.loss.prediction
    loss = JEPAPredictionLoss(
        encoder,
        predictor,
        target=target,
        train_encoder=train_encoder,
        teacher_forcing=settings.teacher_forcing,
        distance=distance,
        distance_coeff=settings.distance_coeff if distance is not None else 0.0,
        weighted=settings.wall_weight != 1.0,
    )
    return loss, settings.target_tau
