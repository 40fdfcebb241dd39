"""The encoder losses, by name: one :class:`EncoderLoss` entry each, holding everything about it.

An entry is the name an :class:`~torchrl_jepa.approaches.Approach` lists in ``encoder_losses``,
the dataclass of its settings (the recipe's ``train.loss.<name>`` block, one field per key) and
the factory of its :class:`~torchrl.objectives.LossModule`. The approach table validates its
loss names here, the trainer builds the losses from here and the recipe's defaults list the
blocks from here, so a new loss is one :func:`register_encoder_loss` call::

    @dataclass
    class SlownessSettings:
        coeff: float = 1.0

    register_encoder_loss(
        EncoderLoss("slowness", SlownessSettings, lambda s, ctx: SlownessLoss(ctx.encoder, s.coeff))
    )
    # then: Approach("Slow", ("slowness",), sep=True), and train.loss.slowness.coeff=0.5
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from torch import nn
from torchrl.objectives import LossModule

from torchrl_jepa.objectives.contrastive import ContrastiveLoss
from torchrl_jepa.objectives.inverse_dynamics import InverseDynamicsLoss
from torchrl_jepa.objectives.regressive import RegressiveLoss
from torchrl_jepa.objectives.value_distance import PAPER_HYPERPARAMETERS, ValueDistanceLoss
from torchrl_jepa.objectives.vcreg import VCRegLoss
from torchrl_jepa.validation import check_range, check_types

__all__ = [
    "ENCODER_LOSSES",
    "GOALS",
    "PREDICTION_BLOCK",
    "EncoderLoss",
    "LossContext",
    "ValueSettings",
    "get_encoder_loss",
    "register_encoder_loss",
]


@dataclass(frozen=True)
class LossContext:
    """What a loss factory gets besides its settings: the approach (its ``value_distance``...),
    the encoder it shapes and the value distance module (None without one)."""

    approach: Any
    encoder: nn.Module
    distance: nn.Module | None


@dataclass(frozen=True)
class EncoderLoss:
    """One encoder loss.

    Attributes:
        name: the name approaches list and the recipe's block (``train.loss.<name>``).
        settings: a dataclass of its settings (all fields with defaults; validated on init).
        build: ``build(settings, context) -> LossModule``.
        target_tau: the τ of its target network's updates (used if the loss has a target).
        joins: whether it also trains for approaches that do not list it (``idm``: when its
            ``coeff`` > 0).
        min_batch_size: the smallest ``train.batch_size`` it works with (statistics over a
            batch need 2).
    """

    name: str
    settings: type
    build: Callable[[Any, LossContext], LossModule]
    target_tau: Callable[[Any], float] = lambda settings: 1.0
    joins: Callable[[Any], bool] = lambda settings: False
    min_batch_size: Callable[[Any], int] = lambda settings: 1


#: the registered encoder losses, in the order their terms are summed
ENCODER_LOSSES: dict[str, EncoderLoss] = {}
#: the block of the JEPA prediction loss L_pred (``train.loss.prediction``), no encoder loss
PREDICTION_BLOCK = "prediction"


def register_encoder_loss(loss: EncoderLoss) -> EncoderLoss:
    """Make ``loss`` the encoder loss ``loss.name``; returns it."""
    if not (isinstance(loss.settings, type) and dataclasses.is_dataclass(loss.settings)):
        raise TypeError(f"an encoder loss's settings must be a dataclass, got {loss.settings!r}")
    if loss.name == PREDICTION_BLOCK or ENCODER_LOSSES.get(loss.name, loss) is not loss:
        raise ValueError(f"encoder loss name {loss.name!r} is taken")
    ENCODER_LOSSES[loss.name] = loss
    return loss


def get_encoder_loss(name: str) -> EncoderLoss:
    if name not in ENCODER_LOSSES:
        raise ValueError(f"unknown encoder loss {name!r}; registered: {list(ENCODER_LOSSES)}")
    return ENCODER_LOSSES[name]


# ---- the built-in losses

#: ``train.loss.value.goals``
GOALS = ("batch", "trajectory")
#: ``train.loss.value.random_goals``: where the random part of the trajectory goals comes from
RANDOM_GOALS = ("dataset", "layout")


@dataclass
class ValueSettings:
    """``train.loss.value``: L_VF (the value distance loss).

    ``gamma`` / ``expectile``: γ and τ for every distance (None: ``per_distance``'s for the
    approach's distance, else the paper's, :data:`PAPER_HYPERPARAMETERS`). ``per_distance``:
    e.g. ``{"iqe": {"gamma": 0.98, "expectile": 0.8}}`` (Table 2's scale sets it). The run's
    config holds them resolved (:meth:`resolved`): numbers, ``per_distance`` None.

    ``goals``: batch (the paper's: each window's last frame + ``num_random_goals`` batch
    frames) | trajectory (also one goal per state from its own trajectory: ``p_trajgoal``
    geometric offsets of parameter 1 - gamma, ``p_futuregoal`` uniform later frames, the rest
    random frames). ``random_goals``: those random frames drawn from the whole dataset
    (HILP's), or from the trajectories of the state's own layout (``layout``: reachable goals
    beyond its own trajectory; the same draw where the data has one layout). ``target_tau``:
    1.0, V_bar a plain stop-gradient (the paper); HILP: 0.005.
    """

    gamma: float | None = None
    expectile: float | None = None
    per_distance: dict[str, dict[str, float]] | None = None
    target_tau: float = 1.0
    num_random_goals: int = 16
    goals: str = "batch"
    p_trajgoal: float = 0.625
    p_futuregoal: float = 0.0
    random_goals: str = "dataset"

    def __post_init__(self):
        check_types(self)
        for name in ("gamma", "expectile"):
            check_range(name, getattr(self, name), 0, 1, low_open=True, high_open=True)
        _check_per_distance(self.per_distance)
        check_range("target_tau", self.target_tau, 0, 1, low_open=True)
        check_range("num_random_goals", self.num_random_goals, 0)
        if self.goals not in GOALS:
            raise ValueError(f"goals must be one of {list(GOALS)}, got {self.goals!r}")
        for name in ("p_trajgoal", "p_futuregoal"):
            check_range(name, getattr(self, name), 0, 1)
        if self.p_trajgoal + self.p_futuregoal > 1:
            raise ValueError(
                f"p_trajgoal + p_futuregoal must be <= 1 (the rest are random goals), got"
                f" {self.p_trajgoal} + {self.p_futuregoal}"
            )
        if self.random_goals not in RANDOM_GOALS:
            raise ValueError(
                f"random_goals must be one of {list(RANDOM_GOALS)}, got {self.random_goals!r}"
            )
        if self.random_goals != "dataset" and (
            self.goals != "trajectory" or self.p_trajgoal + self.p_futuregoal >= 1
        ):
            raise ValueError(
                f"random_goals={self.random_goals!r} picks where the random trajectory goals come"
                " from, but there are none: set goals=trajectory and p_trajgoal + p_futuregoal"
                f" < 1 (got goals={self.goals!r}, {self.p_trajgoal} + {self.p_futuregoal})"
            )

    def resolved(self, distance: str | None) -> ValueSettings:
        """These settings with ``gamma`` / ``expectile`` the values the loss with ``distance``
        uses (None for ``distance`` None: no value loss) and ``per_distance`` None. The one place
        where γ and τ are chosen; resolving twice changes nothing."""
        if distance is None:
            return dataclasses.replace(self, gamma=None, expectile=None, per_distance=None)
        chosen = {**PAPER_HYPERPARAMETERS[distance], **(self.per_distance or {}).get(distance, {})}
        for name in ("gamma", "expectile"):
            if getattr(self, name) is not None:
                chosen[name] = getattr(self, name)
        return dataclasses.replace(
            self,
            gamma=float(chosen["gamma"]),
            expectile=float(chosen["expectile"]),
            per_distance=None,
        )


def _check_per_distance(per_distance: dict | None) -> None:
    for distance, values in (per_distance or {}).items():
        if distance not in PAPER_HYPERPARAMETERS or not isinstance(values, dict):
            raise ValueError(
                f"per_distance must map distances among {list(PAPER_HYPERPARAMETERS)} to"
                f" {{gamma, expectile}}, got {distance!r}: {values!r}"
            )
        for name, value in values.items():
            key = f"per_distance.{distance}.{name}"
            if name not in ("gamma", "expectile"):
                raise ValueError(f"{key} is no setting; valid: gamma, expectile")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{key} must be a number, got {value!r}")
            check_range(key, value, 0, 1, low_open=True, high_open=True)


def _value(s: ValueSettings, ctx: LossContext) -> LossModule:
    s = s.resolved(ctx.approach.value_distance)
    loss = ValueDistanceLoss(
        ctx.encoder,
        ctx.distance,
        gamma=s.gamma,
        expectile=s.expectile,
        num_random_goals=s.num_random_goals,
        # tau = 1 (a copy after every step) is the stop-gradient: no second encoder pass
        target_encoder=s.target_tau < 1,
    )
    if s.goals == "trajectory":  # the sampler relabels one goal per state
        loss.set_keys(goal="goal")
    return loss


@dataclass
class VCRegSettings:
    """``train.loss.vcreg``: VCReg (None coefficients: :class:`VCRegLoss`'s, PLDM's Wall values;
    ``over``: batch (Wall) | batch_time (Maze); ``std_t_coeff`` / ``sim_t_coeff``: PLDM's std over
    time (Wall 0.24535) and temporal smoothness (Wall 0.74242), 0: off)."""

    std_coeff: float | None = None
    cov_coeff: float | None = None
    over: str = "batch"
    std_t_coeff: float = 0.0
    sim_t_coeff: float = 0.0

    def __post_init__(self):
        check_types(self)
        if self.over not in ("batch", "batch_time"):
            raise ValueError(f"over must be one of ['batch', 'batch_time'], got {self.over!r}")
        for name in ("std_coeff", "cov_coeff", "std_t_coeff", "sim_t_coeff"):
            check_range(name, getattr(self, name), 0)


def _vcreg(s: VCRegSettings, ctx: LossContext) -> LossModule:
    coeffs = {"std_coeff": s.std_coeff, "cov_coeff": s.cov_coeff}
    return VCRegLoss(
        ctx.encoder,
        over=s.over,
        std_t_coeff=s.std_t_coeff,
        sim_t_coeff=s.sim_t_coeff,
        **{k: v for k, v in coeffs.items() if v is not None},
    )


@dataclass
class IDMSettings:
    """``train.loss.idm``: PLDM's inverse-dynamics term (Wall 1.072; a fixed random head),
    trained with any approach when ``coeff`` > 0; actions are divided by ``action_scale``."""

    coeff: float = 0.0
    action_scale: float = 1.0

    def __post_init__(self):
        check_types(self)
        check_range("coeff", self.coeff, 0)
        check_range("action_scale", self.action_scale, 0, low_open=True)


@dataclass
class ContrastiveSettings:
    """``train.loss.contrastive``: the InfoNCE temperature."""

    temperature: float = 1.0

    def __post_init__(self):
        check_types(self)
        check_range("temperature", self.temperature, 0, low_open=True)


@dataclass
class RegressiveSettings:
    """``train.loss.regressive``: no settings."""


register_encoder_loss(
    EncoderLoss("value", ValueSettings, _value, target_tau=lambda s: s.target_tau)
)
register_encoder_loss(
    EncoderLoss(
        "vcreg",
        VCRegSettings,
        _vcreg,
        min_batch_size=lambda s: 2 if s.over == "batch" else 1,
    )
)
register_encoder_loss(
    EncoderLoss(
        "idm",
        IDMSettings,
        lambda s, ctx: InverseDynamicsLoss(
            ctx.encoder, ctx.encoder.latent_dim, coeff=s.coeff, action_scale=s.action_scale
        ),
        joins=lambda s: s.coeff > 0,
    )
)
register_encoder_loss(
    EncoderLoss(
        "contrastive",
        ContrastiveSettings,
        lambda s, ctx: ContrastiveLoss(ctx.encoder, temperature=s.temperature),
        min_batch_size=lambda s: 2,
    )
)
register_encoder_loss(
    EncoderLoss("regressive", RegressiveSettings, lambda s, ctx: RegressiveLoss(ctx.encoder))
)
