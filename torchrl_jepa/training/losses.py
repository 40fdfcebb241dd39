"""The loss registry: the loss modules a phase trains, by the names an
:class:`~torchrl_jepa.approaches.Approach` lists (``encoder_losses``), each with the τ of its
target network.

Adding an encoder loss is one builder and one :data:`ENCODER_LOSSES` entry (and the name in
:data:`~torchrl_jepa.approaches.ENCODER_LOSSES`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from torch import nn
from torchrl.objectives import LossModule

from torchrl_jepa.approaches import Approach
from torchrl_jepa.objectives import (
    ContrastiveLoss,
    JEPAPredictionLoss,
    RegressiveLoss,
    ValueDistanceLoss,
    VCRegLoss,
)
from torchrl_jepa.objectives.inverse_dynamics import InverseDynamicsLoss
from torchrl_jepa.training.config import TrainConfig


@dataclass(frozen=True)
class LossSpec:
    """How to build one loss: ``build(config, approach, encoder, distance)``, and the τ of its
    target network's updates (``target_tau(config)``; used only if the loss has a target)."""

    build: Callable[[TrainConfig, Approach, nn.Module, nn.Module | None], LossModule]
    target_tau: Callable[[TrainConfig], float] = lambda cfg: cfg.value_target_tau


def _value(cfg: TrainConfig, a: Approach, encoder: nn.Module, distance) -> LossModule:
    loss = ValueDistanceLoss(
        encoder,
        distance,
        **cfg.value_hyperparameters(a.value_distance),
        num_random_goals=cfg.num_random_goals,
        # tau = 1 (a copy after every step) is the stop-gradient: no second encoder pass
        target_encoder=cfg.value_target_tau < 1,
    )
    if cfg.goals == "trajectory":  # the sampler relabels one goal per state
        loss.set_keys(goal="goal")
    return loss


def _vcreg(cfg: TrainConfig, a: Approach, encoder: nn.Module, distance) -> LossModule:
    coeffs = {"std_coeff": cfg.vcreg_std_coeff, "cov_coeff": cfg.vcreg_cov_coeff}
    return VCRegLoss(
        encoder,
        over=cfg.vcreg_over,
        std_t_coeff=cfg.vcreg_std_t_coeff,
        sim_t_coeff=cfg.vcreg_sim_t_coeff,
        **{k: v for k, v in coeffs.items() if v is not None},
    )


def _idm(cfg: TrainConfig, a: Approach, encoder: nn.Module, distance) -> LossModule:
    return InverseDynamicsLoss(
        encoder, encoder.latent_dim, coeff=cfg.idm_coeff, action_scale=cfg.idm_action_scale
    )


def _contrastive(cfg: TrainConfig, a: Approach, encoder: nn.Module, distance) -> LossModule:
    return ContrastiveLoss(encoder, temperature=cfg.contrastive_temperature)


def _regressive(cfg: TrainConfig, a: Approach, encoder: nn.Module, distance) -> LossModule:
    return RegressiveLoss(encoder)


# in the order their terms are summed; "idm" (PLDM's extra head) joins when train.idm_coeff > 0
ENCODER_LOSSES: dict[str, LossSpec] = {
    "value": LossSpec(_value),
    "vcreg": LossSpec(_vcreg),
    "idm": LossSpec(_idm),
    "contrastive": LossSpec(_contrastive),
    "regressive": LossSpec(_regressive),
}


def encoder_losses(
    config: TrainConfig, approach: Approach, encoder: nn.Module, distance: nn.Module | None
) -> dict[str, tuple[LossModule, float]]:
    """``{name: (loss, target τ)}`` of the approach's encoder losses on ``encoder``."""
    wanted = set(approach.encoder_losses) | ({"idm"} if config.idm_coeff > 0 else set())
    return {
        name: (spec.build(config, approach, encoder, distance), spec.target_tau(config))
        for name, spec in ENCODER_LOSSES.items()
        if name in wanted
    }


def prediction_loss(
    config: TrainConfig,
    encoder: nn.Module,
    predictor: nn.Module,
    target: str,
    train_encoder: bool = True,
) -> tuple[LossModule, float]:
    """L_pred (``target``: ``"online"``, ``"ema"`` or ``"detach"``) and its target τ."""
    loss = JEPAPredictionLoss(
        encoder,
        predictor,
        target=target,
        train_encoder=train_encoder,
        teacher_forcing=config.teacher_forcing,
    )
    return loss, config.prediction_target_tau
