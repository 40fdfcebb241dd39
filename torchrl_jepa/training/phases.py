"""An approach's training phases (Sep: encoder, then predictor; joint: joint, then the
predictor alone up to P updates; two-level: pred_VCReg's joint and predictor phases, then the
planning space, then the map into it)."""

from __future__ import annotations

from dataclasses import dataclass, field

from torch import nn
from torchrl.objectives import LossModule

from torchrl_jepa.approaches import Approach, get_approach
from torchrl_jepa.objectives import LatentMapLoss
from torchrl_jepa.training.config import TrainConfig
from torchrl_jepa.training.losses import encoder_losses, prediction_loss

#: the window key of the planning encoder's latents in two-level's map phase
PLANNING_LATENT = "planning_latent"


@dataclass
class Phase:
    """One training phase: its losses, what it trains and for how long.

    ``encoder`` encodes each window once for every loss (``latent`` key; None: the losses
    encode themselves); modules in ``frozen`` are not optimised and run in eval mode.
    ``latent_inputs``: the losses read nothing but frozen encoders' latents (and actions), so
    windows of precomputed latents can replace the frames
    (:meth:`~torchrl_jepa.data.OfflineDataset.encode_latents`): those of ``encoder`` under
    ``latent`` and those of each ``extra_latents`` encoder under its key (together:
    :attr:`latent_encoders`). ``target_taus``: the τ of the target-network updates of each loss
    (used for losses that have a target).
    """

    name: str
    losses: nn.ModuleDict
    steps: int
    encoder: nn.Module | None
    frozen: tuple[nn.Module, ...] = ()
    latent_inputs: bool = False
    target_taus: dict[str, float] = field(default_factory=dict)
    extra_latents: dict[str, nn.Module] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.latent_inputs:
            if self.encoder is None:
                raise ValueError(f"phase {self.name!r}: latent_inputs needs an encoder")
            thawed = [k for k, m in self.latent_encoders.items() if self._thawed(m)]
            if thawed:
                raise ValueError(
                    f"phase {self.name!r} reads precomputed latents {thawed} of encoders it"
                    " trains: latent_inputs needs them frozen"
                )
        elif self.extra_latents:
            raise ValueError(f"phase {self.name!r}: extra_latents needs latent_inputs")

    def _thawed(self, module: nn.Module) -> bool:
        return all(module is not m for m in self.frozen)

    @property
    def trains_encoder(self) -> bool:
        return self.encoder is not None and self._thawed(self.encoder)

    @property
    def latent_encoders(self) -> dict[str, nn.Module]:
        """The frozen encoders whose latents the windows of a ``latent_inputs`` phase carry, by
        window key: ``{"latent": encoder, **extra_latents}`` (empty without ``latent_inputs``)."""
        if not self.latent_inputs:
            return {}
        return {"latent": self.encoder, **self.extra_latents}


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
    """The phases of ``approach``; every approach ends with ``config.steps`` encoder updates
    and :func:`predictor_updates` predictor updates.

    * Sep: ``encoder`` (E steps), then ``predictor`` (P steps on the frozen encoder's latents);
    * joint: ``joint`` (E steps), then ``predictor`` (P - E steps, none if P = E);
    * two-level: the joint approach's phases of its prediction level (pred_VCReg's: the same
      losses built in the same order), then ``planning`` (E steps of the planning level's
      losses on the planning encoder, everything else frozen), then ``map`` (P steps of
      :class:`~torchrl_jepa.objectives.LatentMapLoss` on both frozen encoders' latents,
      precomputed under ``latent`` and :data:`PLANNING_LATENT`).
    """
    cfg, a, p = config, approach, predictor_updates(config)

    def predictor_phase(steps: int) -> Phase:  # L_pred on the frozen encoder's latents
        # the planning distance term (train.loss.prediction.distance_coeff), frozen with E
        d = distance if cfg.loss.prediction.distance_coeff > 0 else None
        if d is None and cfg.loss.prediction.distance_coeff > 0:
            raise ValueError(
                "train.loss.prediction.distance_coeff > 0 needs the value distance: pass distance"
            )
        pred = prediction_loss(cfg, encoder, predictor, "detach", train_encoder=False, distance=d)
        frozen = (encoder,) if d is None else (encoder, d)
        return _phase("predictor", {"pred": pred}, steps, encoder, frozen=frozen,
                      latent_inputs=True)  # fmt: skip

    if a.sep:
        losses = encoder_losses(cfg, a, encoder, distance)
        return [_phase("encoder", losses, cfg.steps, encoder), predictor_phase(p)]
    if p < cfg.steps:
        raise ValueError(
            f"train.predictor_steps ({p}) must be >= train.steps ({cfg.steps}) for the joint"
            f" approach {a.name}: its E joint steps are predictor updates too"
        )
    pred = prediction_loss(cfg, encoder, predictor, target=a.prediction_target)
    joint = _phase("joint", {"pred": pred, **encoder_losses(cfg, a, encoder, distance)},
                   cfg.steps, encoder)  # fmt: skip
    prediction = [joint] + ([predictor_phase(p - cfg.steps)] if p > cfg.steps else [])
    if not a.two_level:
        return prediction
    level = get_approach(a.planning_level)  # then the planning space, then the map into it
    planning = encoder_losses(cfg, level, planning_encoder, distance)
    latent_map_loss = LatentMapLoss(encoder, planning_encoder, latent_map)
    latent_map_loss.set_keys(planning_latent=PLANNING_LATENT)
    return [
        *prediction,
        _phase("planning", planning, cfg.steps, planning_encoder, frozen=(encoder, predictor)),
        _phase(
            "map",
            {"map": (latent_map_loss, cfg.loss.value.target_tau)},
            p,
            encoder,
            frozen=(encoder, predictor, planning_encoder),
            latent_inputs=True,
            extra_latents={PLANNING_LATENT: planning_encoder},
        ),
    ]
