"""An approach's training phases (Sep: encoder, then predictor; joint: joint, then the
predictor alone up to P updates; two-level: prediction space, planning space, map)."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import nn
from torchrl.objectives import LossModule

from torchrl_jepa.approaches import Approach, get_approach
from torchrl_jepa.objectives import LatentMapLoss
from torchrl_jepa.training.config import TrainConfig
from torchrl_jepa.training.losses import encoder_losses, prediction_loss


@dataclass
class Phase:
    """One training phase: its losses, what it trains and for how long.

    ``encoder`` encodes each window once for every loss (``latent`` key; None: the losses
    encode themselves); modules in ``frozen`` are not optimised and run in eval mode.
    ``latent_inputs``: the losses read nothing but the frozen encoder's latents (and actions),
    so windows of precomputed latents can replace the frames
    (:meth:`~torchrl_jepa.data.OfflineDataset.encode_latents`). ``target_taus``: the τ of the
    target-network updates of each loss (used for losses that have a target).
    """

    name: str
    losses: nn.ModuleDict
    steps: int
    encoder: nn.Module | None
    frozen: tuple[nn.Module, ...] = ()
    latent_inputs: bool = False
    target_taus: dict[str, float] = field(default_factory=dict)

    @property
    def trains_encoder(self) -> bool:
        return self.encoder is not None and all(self.encoder is not m for m in self.frozen)


def _phase(name: str, losses: dict[str, tuple[LossModule, float]], steps: int, encoder, **kw):
    modules = nn.ModuleDict({k: loss for k, (loss, _) in losses.items()})
    taus = {k: tau for k, (_, tau) in losses.items()}
    if encoder is not None:  # the step encodes a window once (or samples cached latents)
        for loss in modules.values():
            loss.set_keys(latent="latent")
    return Phase(name, modules, steps, encoder, target_taus=taus, **kw)


def predictor_updates(config: TrainConfig) -> int:
    """P: the predictor updates of a run (``predictor_steps``, default ``steps``)."""
    return config.steps if config.predictor_steps is None else config.predictor_steps


def build_phases(
    approach: Approach,
    config: TrainConfig,
    encoder: nn.Module,
    predictor: nn.Module,
    distance: nn.Module | None = None,
    planning_encoder: nn.Module | None = None,
    latent_map: nn.Module | None = None,
) -> list[Phase]:
    """The phases of ``approach``; every Table-1 approach ends with ``config.steps`` encoder
    updates and :func:`predictor_updates` predictor updates."""
    cfg, a, p = config, approach, predictor_updates(config)

    def predictor_phase(steps: int) -> Phase:  # L_pred on the frozen encoder's latents
        pred = prediction_loss(cfg, encoder, predictor, target="detach", train_encoder=False)
        return _phase("predictor", {"pred": pred}, steps, encoder, frozen=(encoder,),
                      latent_inputs=True)  # fmt: skip

    if a.sep:
        losses = encoder_losses(cfg, a, encoder, distance)
        return [_phase("encoder", losses, cfg.steps, encoder), predictor_phase(p)]
    pred = prediction_loss(cfg, encoder, predictor, target=a.prediction_target)
    joint = _phase("joint", {"pred": pred, **encoder_losses(cfg, a, encoder, distance)},
                   cfg.steps, encoder)  # fmt: skip
    if not a.two_level:
        if p < cfg.steps:
            raise ValueError(
                f"train.predictor_steps ({p}) must be >= train.steps ({cfg.steps}) for the joint"
                f" approach {a.name}: its E joint steps are predictor updates too"
            )
        return [joint] + ([predictor_phase(p - cfg.steps)] if p > cfg.steps else [])
    level = get_approach(a.planning_level)  # then the planning space, then the map into it
    planning = encoder_losses(cfg, level, planning_encoder, distance)
    latent_map_loss = (
        LatentMapLoss(encoder, planning_encoder, latent_map),
        cfg.loss.value.target_tau,
    )
    return [
        joint,
        _phase("planning", planning, cfg.steps, planning_encoder, frozen=(encoder, predictor)),
        _phase(
            "map",
            {"map": latent_map_loss},
            p,
            encoder,
            frozen=(encoder, predictor, planning_encoder),
        ),  # fmt: skip
    ]
