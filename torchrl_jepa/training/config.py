"""The trainer's settings: :class:`TrainConfig` (the recipe's ``train`` group) with its blocks
``optim`` (:class:`OptimConfig`, the learning-rate schedule of a phase) and ``loss`` (one block per
registered encoder loss, :data:`~torchrl_jepa.objectives.registry.ENCODER_LOSSES`, and
``prediction`` for L_pred), as TorchRL's recipes group ``optim`` and ``loss``."""

from __future__ import annotations

import dataclasses
import difflib
import math
from dataclasses import dataclass, field
from typing import Any

from torchrl_jepa.objectives.registry import ENCODER_LOSSES, PREDICTION_BLOCK
from torchrl_jepa.validation import FieldError, check_range, check_types

SCHEDULES = ("cosine", "pldm")


def _unknown_keys(where: str, given: dict, valid: list[str]) -> None:
    unknown = sorted(set(given) - set(valid))
    if unknown:
        hints = [difflib.get_close_matches(k, valid, n=1) for k in unknown]
        named = ", ".join(
            f"{k!r}" + (f" (did you mean {h[0]!r}?)" if h else "")
            for k, h in zip(unknown, hints, strict=True)
        )
        raise ValueError(f"{where} has no key {named}; valid: {sorted(valid)}")


def block(where: str, cls: type, values: Any):
    """``cls(**values)`` (``values`` a dict, or already a ``cls``), with unknown keys and invalid
    values named by their full key ``where.field``."""
    if isinstance(values, cls):
        return values
    if not isinstance(values, dict):
        raise ValueError(f"{where} must be a mapping of settings, got {values!r}")
    _unknown_keys(where, values, [f.name for f in dataclasses.fields(cls)])
    try:
        return cls(**values)
    except FieldError as err:
        raise ValueError(f"{where}.{err}") from None
    except (TypeError, ValueError) as err:
        message = str(err)
        raise ValueError(
            message if message.startswith(f"{where}.") else f"{where}.{message}"
        ) from None


@dataclass
class PredictionSettings:
    """``train.loss.prediction``: L_pred. ``target_tau``: the EMA target encoder of pred_EMA;
    ``teacher_forcing``: L_pred from the true latent at every step (default: rollout);
    ``distance_coeff``: λ of the squared planning distance between each prediction and its
    target, added to L_pred where the predictor trains alone on the frozen encoder (an approach
    with L_VF: the value distance, on the spatial model's head; 0: the paper's L_pred);
    ``wall_weight``: the weight in L_pred of a step whose outcome the layout decides (the Wall's
    steps stopped by the middle wall or through its door: ``Task.wall_step_weights``) against 1
    for the others (1: the paper's L_pred)."""

    target_tau: float = 0.01
    teacher_forcing: bool = False
    distance_coeff: float = 0.0
    wall_weight: float = 1.0

    def __post_init__(self):
        check_types(self)
        check_range("target_tau", self.target_tau, 0, 1, low_open=True)
        check_range("distance_coeff", self.distance_coeff, 0)
        check_range("wall_weight", self.wall_weight, 0)


class LossConfigs(dict):
    """``train.loss``: ``{name: settings}`` of every registered encoder loss and of
    ``prediction``, read as ``loss.value.gamma`` or ``loss["value"].gamma``."""

    def __init__(self, values: dict[str, Any] | None = None):
        values = dict(values or {})
        names = [*ENCODER_LOSSES, PREDICTION_BLOCK]
        _unknown_keys("loss", values, names)
        super().__init__(
            {
                name: block(
                    f"loss.{name}",
                    ENCODER_LOSSES[name].settings if name in ENCODER_LOSSES else PredictionSettings,
                    values.get(name, {}),
                )
                for name in names
            }
        )

    def __getattr__(self, name: str):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None

    def replace(self, **blocks) -> LossConfigs:
        return LossConfigs({**self, **blocks})


@dataclass
class OptimConfig:
    """``train.optim``: Adam, a linear warm-up and a cosine decay per phase.

    ``schedule="cosine"``: peak ``lr``, ``warmup_steps``, cosine to ``min_lr_fraction`` of the
    peak, ``weight_decay``, ``grad_clip`` (ours). ``schedule="pldm"``: PLDM's optimiser, ``lr`` read
    as its base_lr (peak ``lr * batch_size / 256``, 10 % warm-up, decay to 1e-3 of the peak, weight
    decay 1e-6, no clipping; the other four keys are ignored).
    """

    schedule: str = "cosine"
    lr: float = 0.0028
    warmup_steps: int = 50
    min_lr_fraction: float = 0.0
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0

    def __post_init__(self):
        check_types(self)
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {list(SCHEDULES)}, got {self.schedule!r}")
        check_range("warmup_steps", self.warmup_steps, 0)
        check_range("min_lr_fraction", self.min_lr_fraction, 0, 1)
        for name in ("lr", "grad_clip"):
            check_range(name, getattr(self, name), 0, low_open=True)
        check_range("weight_decay", self.weight_decay, 0)

    def settings(self, phase_steps: int, batch_size: int) -> OptimizerSettings:
        """The settings of one phase of ``phase_steps`` steps (``batch_size``: PLDM's peak)."""
        if self.schedule == "pldm":
            return OptimizerSettings(
                peak_lr=self.lr * batch_size / 256,
                warmup_steps=int(0.1 * phase_steps),
                min_lr_fraction=1e-3,
                weight_decay=1e-6,
                grad_clip=None,
            )
        return OptimizerSettings(
            self.lr,
            min(self.warmup_steps, phase_steps),
            self.min_lr_fraction,
            self.weight_decay,
            self.grad_clip,
        )


@dataclass
class TrainConfig:
    """Hyperparameters of :class:`WorldModelTrainer` (the recipe's ``train`` group mirrors it:
    ``train.steps``, ``train.optim.lr``, ``train.loss.value.gamma``, ...).

    The update budget: every Table-1 approach ends with ``steps`` (E) encoder updates and
    ``predictor_steps`` (P, default E) predictor updates. Sep approaches run E encoder steps, then
    P predictor steps on the frozen encoder; joint approaches run E joint steps (encoder and
    predictor), then P - E predictor steps on the frozen encoder (P >= E). ``two_level`` trains its
    prediction level as pred_VCReg (E joint steps, P - E predictor steps), then its planning
    encoder (E steps), then the map h between the two (P steps on both frozen encoders' latents).

    ``encoder_from`` (the recipe's, Sep approaches only): a finished run directory whose encoder
    phase this run's would repeat; the run loads its encoder and starts at the predictor phase
    (:mod:`torchrl_jepa.experiment.encoder_source`). The trainer never reads it.

    ``optim`` and ``loss`` take dicts too (``TrainConfig(optim={"lr": 1e-3})``).
    """

    steps: int = 1000  # E: encoder-updating steps (Sep: the encoder phase; joint: joint steps)
    predictor_steps: int | None = None  # P: predictor updates (None: E)
    batch_size: int = 64  # windows per step
    slice_len: int = 17  # frames per window (16 transitions, the paper's segments)
    bf16: bool = False  # bf16 autocast (the recipe's default: auto, where it beats fp32)
    checkpoint_every: int = 100  # the recipe's checkpoint period (steps)
    threads: int = 2  # the recipe's torch threads
    compile: bool = False  # torch.compile the encoder's training forward (fixed window shape)
    encoder_from: str | None = None  # the recipe's: start after this finished run's encoder phase
    optim: OptimConfig = field(default_factory=OptimConfig)
    loss: LossConfigs = field(default_factory=LossConfigs)

    def __post_init__(self):
        self.optim = block("optim", OptimConfig, self.optim)
        if not isinstance(self.loss, LossConfigs):
            if not isinstance(self.loss, dict):
                raise ValueError(f"loss must be a mapping of loss blocks, got {self.loss!r}")
            self.loss = LossConfigs(self.loss)
        check_types(self)
        for name in ("steps", "predictor_steps"):
            check_range(name, getattr(self, name), 0)
        for name in ("batch_size", "checkpoint_every", "threads"):
            check_range(name, getattr(self, name), 1)
        check_range("slice_len", self.slice_len, 2)
        if self.encoder_from is not None and not self.encoder_from.strip():
            raise FieldError("encoder_from", "encoder_from must name a run directory, got ''")

    def for_approach(self, approach) -> TrainConfig:
        """This config with the value loss's γ and τ resolved for ``approach`` (its value
        distance; None for an approach without L_VF): what a run trains with and stores."""
        value = self.loss.value.resolved(approach.value_distance)
        return dataclasses.replace(self, loss=self.loss.replace(value=value))

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain nested dicts (``train``'s keys; what a checkpoint stores)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["optim"] = dataclasses.asdict(self.optim)
        out["loss"] = {name: dataclasses.asdict(block) for name, block in self.loss.items()}
        return out

    def optimizer_settings(self, phase_steps: int) -> OptimizerSettings:
        """``optim``'s settings of one phase of ``phase_steps`` steps."""
        return self.optim.settings(phase_steps, self.batch_size)


@dataclass(frozen=True)
class OptimizerSettings:
    """What :meth:`OptimConfig.settings` resolves a schedule to."""

    peak_lr: float
    warmup_steps: int
    min_lr_fraction: float
    weight_decay: float
    grad_clip: float | None

    def lr(self, step: int, total: int) -> float:
        """The learning rate of step ``step`` (0-based) of a ``total``-step phase."""
        return self.peak_lr * lr_factor(step, total, self.warmup_steps, self.min_lr_fraction)


def lr_factor(step: int, total: int, warmup: int, min_fraction: float = 0.0) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to ``min_fraction``."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return min_fraction + (1 - min_fraction) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))
