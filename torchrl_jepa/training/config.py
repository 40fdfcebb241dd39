"""The trainer's settings: :class:`TrainConfig` (the recipe's ``train`` group) and the
learning-rate schedule of a phase (:class:`OptimizerSettings`, :func:`lr_factor`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from torchrl_jepa.objectives.value_distance import PAPER_HYPERPARAMETERS
from torchrl_jepa.validation import check_range, check_types

VALUE_DEFAULTS = PAPER_HYPERPARAMETERS  # the paper's γ, τ per distance


@dataclass
class TrainConfig:
    """Hyperparameters of :class:`WorldModelTrainer` (the recipe's ``train`` group mirrors it).

    The update budget: every Table-1 approach ends with ``steps`` (E) encoder updates and
    ``predictor_steps`` (P, default E) predictor updates. Sep approaches run E encoder steps, then
    P predictor steps on the frozen encoder; joint approaches run E joint steps (encoder and
    predictor), then P - E predictor steps on the frozen encoder (P >= E). ``two_level`` runs its
    three phases of E, E and P steps.
    """

    steps: int = 1000  # E: encoder-updating steps (Sep: the encoder phase; joint: joint steps)
    predictor_steps: int | None = None  # P: predictor updates (None: E)
    batch_size: int = 64  # windows per step
    slice_len: int = 17  # frames per window (16 transitions, the paper's segments)
    # cosine: peak lr, warmup_steps, cosine to min_lr_fraction, weight_decay, grad_clip (ours);
    # pldm: PLDM's optimiser, lr read as its base_lr (peak lr * batch / 256, 10 % warm-up, decay
    # to 1e-3 of the peak, weight decay 1e-6, no clipping; the other four keys are ignored)
    schedule: str = "cosine"
    lr: float = 0.0028
    warmup_steps: int = 50
    min_lr_fraction: float = 0.0
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0
    # goals of L_VF: batch (the paper's: each window's last frame + num_random_goals batch
    # frames) | trajectory (also one goal per state from its own trajectory: p_trajgoal geometric
    # offsets of parameter 1 - gamma, p_futuregoal uniform later frames, the rest random frames)
    goals: str = "batch"
    p_trajgoal: float = 0.625
    p_futuregoal: float = 0.0
    bf16: bool = False  # bf16 autocast (the recipe's default: auto, where it beats fp32)
    value_target_tau: float = 1.0  # 1.0: V_bar is a plain stop-gradient (the paper); HILP: 0.005
    prediction_target_tau: float = 0.01  # the EMA target encoder of pred_EMA
    gamma: float | None = None  # the value loss's γ for every distance (None: value_defaults)
    expectile: float | None = None  # its expectile τ for every distance (None: value_defaults)
    # γ and τ per distance, e.g. {"iqe": {"gamma": 0.98, "expectile": 0.8}} (a distance or a
    # field left out, or None: the paper's, PAPER_HYPERPARAMETERS); Table 2's scale sets them
    value_defaults: dict[str, dict[str, float]] | None = None
    num_random_goals: int = 16
    vcreg_std_coeff: float | None = None  # None: VCRegLoss's defaults (PLDM's Wall values)
    vcreg_cov_coeff: float | None = None
    vcreg_over: str = "batch"  # batch (Wall) | batch_time (Maze): VCReg's statistics
    vcreg_std_t_coeff: float = 0.0  # PLDM's std over time (Wall 0.24535); 0: off
    vcreg_sim_t_coeff: float = 0.0  # PLDM's temporal smoothness (Wall 0.74242); 0: off
    idm_coeff: float = 0.0  # PLDM's inverse-dynamics term (Wall 1.072), fixed random head; 0: off
    idm_action_scale: float = 1.0  # actions are divided by it for the IDM target
    contrastive_temperature: float = 1.0
    teacher_forcing: bool = False  # L_pred from the true latent at every step (default: rollout)
    checkpoint_every: int = 100  # the recipe's checkpoint period (steps)
    threads: int = 2  # the recipe's torch threads
    compile: bool = False  # torch.compile the encoder's training forward (fixed window shape)

    def __post_init__(self):
        check_types(self)
        for name in ("steps", "warmup_steps", "num_random_goals", "predictor_steps"):
            check_range(name, getattr(self, name), 0)
        for name in ("batch_size", "checkpoint_every", "threads"):
            check_range(name, getattr(self, name), 1)
        check_range("slice_len", self.slice_len, 2)
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule must be one of {list(SCHEDULES)}, got {self.schedule!r}")
        if self.goals not in GOALS:
            raise ValueError(f"goals must be one of {list(GOALS)}, got {self.goals!r}")
        if self.vcreg_over not in ("batch", "batch_time"):
            raise ValueError(
                f"vcreg_over must be one of ['batch', 'batch_time'], got {self.vcreg_over!r}"
            )
        for name in ("p_trajgoal", "p_futuregoal", "min_lr_fraction"):
            check_range(name, getattr(self, name), 0, 1)
        if self.p_trajgoal + self.p_futuregoal > 1:
            raise ValueError(
                f"p_trajgoal + p_futuregoal must be <= 1 (the rest are random goals), got"
                f" {self.p_trajgoal} + {self.p_futuregoal}"
            )
        for name in ("lr", "grad_clip", "idm_action_scale", "contrastive_temperature"):
            check_range(name, getattr(self, name), 0, low_open=True)
        for name in ("gamma", "expectile"):
            check_range(name, getattr(self, name), 0, 1, low_open=True, high_open=True)
        _check_value_defaults(self.value_defaults)
        for name in ("value_target_tau", "prediction_target_tau"):
            check_range(name, getattr(self, name), 0, 1, low_open=True)
        for name in (
            "weight_decay",
            "vcreg_std_coeff",
            "vcreg_cov_coeff",
            "vcreg_std_t_coeff",
            "vcreg_sim_t_coeff",
            "idm_coeff",
        ):
            check_range(name, getattr(self, name), 0)

    def value_hyperparameters(self, distance: str) -> dict[str, float]:
        """``{"gamma", "expectile"}`` of the value loss with ``distance``: ``gamma`` /
        ``expectile`` if set, else ``value_defaults[distance]``, else the paper's."""
        chosen = {**VALUE_DEFAULTS[distance], **(self.value_defaults or {}).get(distance, {})}
        for name in ("gamma", "expectile"):
            if getattr(self, name) is not None:
                chosen[name] = getattr(self, name)
        return {name: float(chosen[name]) for name in ("gamma", "expectile")}

    def optimizer_settings(self, phase_steps: int) -> OptimizerSettings:
        """The Adam + warm-up + cosine settings of one phase of ``phase_steps`` steps.

        ``schedule="cosine"``: peak ``lr``, ``warmup_steps``, decay to ``min_lr_fraction`` of the
        peak, ``weight_decay``, ``grad_clip``. ``schedule="pldm"``: PLDM's optimiser, reading
        ``lr`` as PLDM's ``base_lr`` (the paper's "0.0028"): peak ``lr * batch_size / 256``,
        warm-up over 10 % of the phase, cosine decay to 1e-3 of the peak, weight decay 1e-6,
        no gradient clipping.
        """
        if self.schedule == "pldm":
            return OptimizerSettings(
                peak_lr=self.lr * self.batch_size / 256,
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


SCHEDULES = ("cosine", "pldm")
GOALS = ("batch", "trajectory")


def _check_value_defaults(value_defaults: dict | None) -> None:
    for distance, values in (value_defaults or {}).items():
        if distance not in VALUE_DEFAULTS or not isinstance(values, dict):
            raise ValueError(
                f"value_defaults must map distances among {list(VALUE_DEFAULTS)} to"
                f" {{gamma, expectile}}, got {distance!r}: {values!r}"
            )
        for name, value in values.items():
            key = f"value_defaults.{distance}.{name}"
            if name not in ("gamma", "expectile"):
                raise ValueError(f"{key} is no setting; valid: gamma, expectile")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ValueError(f"{key} must be a number, got {value!r}")
            check_range(key, value, 0, 1, low_open=True, high_open=True)


@dataclass(frozen=True)
class OptimizerSettings:
    """What :meth:`TrainConfig.optimizer_settings` resolves a schedule to."""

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
