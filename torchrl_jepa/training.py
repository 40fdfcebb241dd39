"""Training a JEPA world model with one of the paper's approaches (a small offline loop).

:class:`WorldModelTrainer` builds the loss modules of an :class:`~torchrl_jepa.approaches.Approach`,
runs its phases (Sep: encoder then predictor; joint: one phase) with Adam + warm-up/cosine
learning rate, optional bf16 autocast, gradient clipping and ``SoftUpdate`` target steps, and
exposes a ``state_dict`` that captures everything needed to resume bit-for-bit.

The window is encoded once per step by the trainer (with gradient when the phase trains the
encoder) and handed to every loss under the ``latent`` key, so joint approaches do not pay for an
encoder pass per loss.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from torchrl.objectives import HardUpdate, LossModule, SoftUpdate
from tqdm.auto import tqdm

from torchrl_jepa.approaches import Approach, get_approach
from torchrl_jepa.data import OfflineDataset
from torchrl_jepa.device import autocast, module_device, to_device
from torchrl_jepa.objectives import (
    ContrastiveLoss,
    JEPAPredictionLoss,
    LatentMapLoss,
    RegressiveLoss,
    ValueDistanceLoss,
    VCRegLoss,
)
from torchrl_jepa.objectives.inverse_dynamics import InverseDynamicsLoss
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

    steps: int = 1000
    predictor_steps: int | None = None
    batch_size: int = 64
    slice_len: int = 17
    schedule: str = "cosine"
    lr: float = 0.0028
    warmup_steps: int = 50
    min_lr_fraction: float = 0.0
    weight_decay: float = 0.0
    grad_clip: float | None = 1.0
    goals: str = "batch"
    p_trajgoal: float = 0.625
    p_futuregoal: float = 0.0
    bf16: bool = False
    value_target_tau: float = 1.0
    prediction_target_tau: float = 0.01
    gamma: float | None = None  # the value loss's γ for every distance (None: value_defaults)
    expectile: float | None = None  # its expectile τ for every distance (None: value_defaults)
    # γ and τ per distance, e.g. {"iqe": {"gamma": 0.98, "expectile": 0.8}} (a distance or a
    # field left out, or None: the paper's, PAPER_HYPERPARAMETERS); Table 2's scale sets them
    value_defaults: dict[str, dict[str, float]] | None = None
    num_random_goals: int = 16
    vcreg_std_coeff: float | None = None  # None: VCRegLoss's defaults (PLDM's Wall values)
    vcreg_cov_coeff: float | None = None
    vcreg_over: str = "batch"
    vcreg_std_t_coeff: float = 0.0  # PLDM's std over time (Wall 0.24535); 0: off
    vcreg_sim_t_coeff: float = 0.0  # PLDM's temporal smoothness (Wall 0.74242); 0: off
    idm_coeff: float = 0.0  # PLDM's inverse-dynamics term (Wall 1.072), fixed random head; 0: off
    idm_action_scale: float = 1.0  # actions are divided by it for the IDM target
    contrastive_temperature: float = 1.0
    teacher_forcing: bool = False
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


@dataclass
class Phase:
    """One training phase: its losses, what it trains and for how long.

    ``encoder`` encodes each window once for every loss (``latent`` key; None: the losses
    encode themselves); modules in ``frozen`` are not optimised and run in eval mode.
    ``latent_inputs``: the losses read nothing but the frozen encoder's latents (and actions),
    so windows of precomputed latents can replace the frames
    (:meth:`~torchrl_jepa.data.OfflineDataset.encode_latents`).
    """

    name: str
    losses: nn.ModuleDict
    steps: int
    encoder: nn.Module | None
    frozen: tuple[nn.Module, ...] = ()
    latent_inputs: bool = False

    @property
    def trains_encoder(self) -> bool:
        return self.encoder is not None and all(self.encoder is not m for m in self.frozen)


def _state(module: nn.Module | None) -> dict | None:
    return None if module is None else module.state_dict()


def _without_unused_targets(state: dict[str, Any], losses: nn.Module) -> dict[str, Any]:
    """Drop target-encoder entries that ``losses`` does not have: checkpoints written before
    the value loss took its tau = 1 target as a stop-gradient (the same values) still load."""
    own = losses.state_dict().keys()
    return {k: v for k, v in state.items() if k in own or ".target_encoder_params." not in f".{k}"}


def lr_factor(step: int, total: int, warmup: int, min_fraction: float = 0.0) -> float:
    """Linear warm-up over ``warmup`` steps, then cosine decay to ``min_fraction``."""
    if warmup > 0 and step < warmup:
        return (step + 1) / warmup
    progress = (step - warmup) / max(1, total - warmup)
    return min_fraction + (1 - min_fraction) * 0.5 * (1 + math.cos(math.pi * min(1.0, progress)))


class WorldModelTrainer:
    """Trains ``encoder``, ``predictor`` (and a learnable distance) with an approach's losses.

    Args:
        approach: an approach name of Table 1 or an :class:`Approach`.
        encoder: the state encoder, ``encoder(pixels[, proprio]) -> z [..., D]``.
        predictor: the predictor, ``predictor(z, a) -> z_next``.
        distance: the value distance of L_VF (ignored by approaches without it).
        config: the hyperparameters.
        planning_encoder: two-level approaches only: E_2, trained with the planning level's
            losses (L_VF) after the prediction space.
        latent_map: two-level approaches only: h, regressed from E(s) onto E_2(s) last.

    Example:
        >>> trainer = WorldModelTrainer("VF_quasi", encoder, predictor, IQE(), TrainConfig(steps=10))
        >>> trainer.fit(lambda: replay_buffer.sample())

    The trainer computes where the encoder's parameters live (:attr:`device`): move the modules
    there first; batches (sampled on the CPU) are moved to it at each step.
    """

    def __init__(
        self,
        approach: str | Approach,
        encoder: nn.Module,
        predictor: nn.Module,
        distance: nn.Module | None = None,
        config: TrainConfig | None = None,
        planning_encoder: nn.Module | None = None,
        latent_map: nn.Module | None = None,
    ):
        self.approach = get_approach(approach)
        self.config = config or TrainConfig()
        if self.approach.uses_value and distance is None:
            raise ValueError(f"approach {self.approach.name} needs a value distance module")
        if self.approach.two_level and (planning_encoder is None or latent_map is None):
            raise ValueError(
                f"approach {self.approach.name} needs a planning_encoder and a latent_map"
            )
        self.encoder, self.predictor, self.distance = encoder, predictor, distance
        self.planning_encoder, self.latent_map = planning_encoder, latent_map
        self.device = module_device(encoder)
        elsewhere = [
            name
            for name, module in self._named_modules()
            if any(p.device != self.device for p in module.parameters())
        ]
        if elsewhere:
            raise ValueError(
                f"the {', '.join(elsewhere)} must be on the encoder's device {self.device}: move"
                " every module with .to(device) before building the trainer"
            )
        self.phases = self._build_phases()
        self._compiled: dict[int, nn.Module] = {}
        self.phase_index = 0
        self.step_in_phase = 0
        self.history: list[dict[str, float]] = []
        self._start_phase()

    # ---------------------------------------------------------------- construction
    def _encoder_losses(
        self, approach: Approach | None = None, encoder: nn.Module | None = None
    ) -> dict[str, LossModule]:
        cfg, a = self.config, approach or self.approach
        encoder = encoder or self.encoder
        losses: dict[str, LossModule] = {}
        if "value" in a.encoder_losses:
            losses["value"] = ValueDistanceLoss(
                encoder,
                self.distance,
                **cfg.value_hyperparameters(a.value_distance),
                num_random_goals=cfg.num_random_goals,
                # tau = 1 (a copy after every step) is the stop-gradient: no second encoder pass
                target_encoder=cfg.value_target_tau < 1,
            )
            if cfg.goals == "trajectory":  # the sampler relabels one goal per state
                losses["value"].set_keys(goal="goal")
        if "vcreg" in a.encoder_losses:
            coeffs = {"std_coeff": cfg.vcreg_std_coeff, "cov_coeff": cfg.vcreg_cov_coeff}
            coeffs = {k: v for k, v in coeffs.items() if v is not None}
            losses["vcreg"] = VCRegLoss(
                encoder,
                over=cfg.vcreg_over,
                std_t_coeff=cfg.vcreg_std_t_coeff,
                sim_t_coeff=cfg.vcreg_sim_t_coeff,
                **coeffs,
            )
        if cfg.idm_coeff > 0:
            losses["idm"] = InverseDynamicsLoss(
                encoder,
                encoder.latent_dim,
                coeff=cfg.idm_coeff,
                action_scale=cfg.idm_action_scale,
            )
        if "contrastive" in a.encoder_losses:
            losses["contrastive"] = ContrastiveLoss(
                encoder, temperature=cfg.contrastive_temperature
            )
        if "regressive" in a.encoder_losses:
            losses["regressive"] = RegressiveLoss(encoder)
        return losses

    @property
    def value_gamma(self) -> float | None:
        """γ of the value loss (None if the approach has none)."""
        if self.approach.value_distance is None:
            return None
        return self.config.value_hyperparameters(self.approach.value_distance)["gamma"]

    @property
    def predictor_steps(self) -> int:
        """P: the predictor updates of the run (``train.predictor_steps``, default ``steps``)."""
        cfg = self.config
        return cfg.steps if cfg.predictor_steps is None else cfg.predictor_steps

    def _predictor_phase(self, steps: int) -> Phase:
        """L_pred on the frozen encoder's latents (which may be precomputed)."""
        loss = JEPAPredictionLoss(
            self.encoder,
            self.predictor,
            target="detach",
            train_encoder=False,
            teacher_forcing=self.config.teacher_forcing,
        )
        return Phase(
            "predictor",
            nn.ModuleDict({"pred": loss}),
            steps,
            self.encoder,
            frozen=(self.encoder,),
            latent_inputs=True,
        )

    def _build_phases(self) -> list[Phase]:
        phases = self._phases()
        for phase in phases:  # the step encodes a window once (or samples cached latents)
            if phase.encoder is not None:
                for loss in phase.losses.values():
                    loss.set_keys(latent="latent")
        return phases

    def _phases(self) -> list[Phase]:
        cfg, a = self.config, self.approach
        if a.sep:
            encoder_phase = Phase(
                "encoder", nn.ModuleDict(self._encoder_losses()), cfg.steps, self.encoder
            )
            return [encoder_phase, self._predictor_phase(self.predictor_steps)]
        pred = JEPAPredictionLoss(
            self.encoder,
            self.predictor,
            target=a.prediction_target,
            teacher_forcing=cfg.teacher_forcing,
        )
        joint = nn.ModuleDict({"pred": pred, **self._encoder_losses()})
        phases = [Phase("joint", joint, cfg.steps, self.encoder)]
        if not a.two_level:
            if self.predictor_steps < cfg.steps:
                raise ValueError(
                    f"train.predictor_steps ({self.predictor_steps}) must be >= train.steps"
                    f" ({cfg.steps}) for the joint approach {a.name}: its E joint steps are"
                    " predictor updates too"
                )
            if self.predictor_steps > cfg.steps:  # then the predictor alone, to P updates
                phases.append(self._predictor_phase(self.predictor_steps - cfg.steps))
        else:  # then the planning space, then the map into it
            level = get_approach(a.planning_level)
            phases += [
                Phase(
                    "planning",
                    nn.ModuleDict(self._encoder_losses(level, self.planning_encoder)),
                    cfg.steps,
                    self.planning_encoder,
                    frozen=(self.encoder, self.predictor),
                ),
                Phase(
                    "map",
                    nn.ModuleDict(
                        {"map": LatentMapLoss(self.encoder, self.planning_encoder, self.latent_map)}
                    ),
                    self.predictor_steps,
                    self.encoder,
                    frozen=(self.encoder, self.predictor, self.planning_encoder),
                ),
            ]
        return phases

    def _start_phase(self) -> None:
        if self.done:
            return
        phase = self.phase
        params: dict[int, nn.Parameter] = {}
        for loss in phase.losses.values():
            for p in loss.parameters():
                params.setdefault(id(p), p)
        frozen_ids = {id(p) for m in phase.frozen for p in m.parameters()}
        params = {k: p for k, p in params.items() if k not in frozen_ids}
        self.params = list(params.values())
        opt = self.config.optimizer_settings(phase.steps)
        self.grad_clip = opt.grad_clip
        self.optimizer = torch.optim.Adam(
            self.params, lr=opt.peak_lr, weight_decay=opt.weight_decay
        )
        total = phase.steps
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(  # the factor of OptimizerSettings.lr
            self.optimizer, lambda s: opt.lr(s, total) / opt.peak_lr
        )
        self.updaters = []
        for name, loss in phase.losses.items():
            if any(name.startswith("target_") for name, _ in loss.named_buffers()):
                tau = (
                    self.config.prediction_target_tau
                    if name == "pred"
                    else self.config.value_target_tau
                )
                # tau = 1: the target is a copy of the online net after every step (stop-gradient)
                updater = (
                    HardUpdate(loss, value_network_update_interval=1)
                    if tau >= 1
                    else SoftUpdate(loss, tau=tau)
                )
                self.updaters.append(updater)

    # ---------------------------------------------------------------- training
    @property
    def phase(self) -> Phase:
        return self.phases[self.phase_index]

    @property
    def done(self) -> bool:
        return self.phase_index >= len(self.phases)

    @property
    def updates(self) -> dict[str, int]:
        """Gradient updates of the encoder and of the predictor over the whole run (the budget
        that Table 2 holds equal across approaches)."""
        counts = {"encoder": 0, "predictor": 0}
        for phase in self.phases:
            frozen = {id(p) for m in phase.frozen for p in m.parameters()}
            trained = {id(p) for loss in phase.losses.values() for p in loss.parameters()} - frozen
            for name, module in (("encoder", self.encoder), ("predictor", self.predictor)):
                if any(id(p) in trained for p in module.parameters()):
                    counts[name] += phase.steps
        return counts

    @property
    def total_steps(self) -> int:
        return sum(p.steps for p in self.phases)

    @property
    def global_step(self) -> int:
        return sum(p.steps for p in self.phases[: self.phase_index]) + self.step_in_phase

    def _encode(self, encoder: nn.Module, batch: TensorDictBase, grad: bool) -> torch.Tensor:
        proprio_dim = getattr(encoder, "proprio_dim", 0)
        args = (batch["pixels"],) + ((batch["velocity"],) if proprio_dim else ())
        if grad and self.config.compile:  # the same module and parameters, compiled once
            if id(encoder) not in self._compiled:
                self._compiled[id(encoder)] = torch.compile(encoder)
            encoder = self._compiled[id(encoder)]
        with torch.set_grad_enabled(grad):
            return encoder(*args)

    def train_step(self, batch: TensorDictBase) -> dict[str, float]:
        """One gradient step of the current phase on a ``[B, T+1]`` window batch (of frames, or
        of precomputed ``latent`` when the phase has ``latent_inputs``)."""
        if self.done:
            raise RuntimeError("training is finished")
        phase = self.phase
        for module in self._modules():
            module.train(all(module is not m for m in phase.frozen))
        batch = to_device(batch, self.device)
        with autocast(self.device, self.config.bf16):
            td = batch.copy()
            if "latent" in batch.keys():
                if not phase.latent_inputs:
                    raise ValueError(
                        f"phase {phase.name!r} trains from frames: a batch of precomputed "
                        "'latent' is only accepted by phases with latent_inputs (frozen encoder)"
                    )
            elif phase.encoder is not None:
                td.set("latent", self._encode(phase.encoder, batch, grad=phase.trains_encoder))
            outputs = {name: loss(td) for name, loss in phase.losses.items()}
        # every metric read in one device-to-host copy (one sync on CUDA, not one per value),
        # before the update, so that a non-finite loss stops the run with the weights intact
        losses, names, values, owners = [], [], [], {}
        for name, out in outputs.items():
            for key, value in out.items():
                if key.startswith("loss_"):
                    losses.append(value)
                    names.append(key)
                    owners[key] = name
                    values.append(value.detach().float().reshape(()))
                else:
                    names.append(f"{name}/{key}")
                    values.append(value.detach().float().mean())
        total = sum(losses[1:], losses[0])
        read = torch.stack([*values, total.detach().float()]).tolist()
        metrics: dict[str, float] = dict(zip(names, read[:-1], strict=True))
        for key, name in owners.items():
            if not math.isfinite(metrics[key]):
                raise FloatingPointError(
                    f"{key} of the {name} loss is {metrics[key]} at step {self.global_step} "
                    f"(phase {phase.name}); stopping"
                )
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.grad_clip:
            metrics["grad_norm"] = torch.nn.utils.clip_grad_norm_(
                self.params, self.grad_clip
            ).item()
        self.optimizer.step()
        self.scheduler.step()
        for updater in self.updaters:
            updater.step()
        metrics.update(
            loss=read[-1], lr=self.optimizer.param_groups[0]["lr"], step=self.global_step
        )
        metrics["phase"] = float(self.phase_index)
        self.step_in_phase += 1
        if self.step_in_phase >= phase.steps:
            self.phase_index += 1
            self.step_in_phase = 0
            self._start_phase()
        self.history.append(metrics)
        return metrics

    def fit(
        self,
        sample: Callable[[], TensorDictBase],
        progress: bool = True,
        on_step: Callable[[WorldModelTrainer, dict[str, float]], None] | None = None,
    ) -> list[dict[str, float]]:
        """Train until every phase is done (continuing from the current step after a resume)."""
        with tqdm(
            total=self.total_steps,
            initial=self.global_step,
            desc=f"train {self.approach.name}",
            disable=not progress,
        ) as bar:
            while not self.done:
                phase_name = self.phase.name
                metrics = self.train_step(sample())
                bar.set_postfix(phase=phase_name, loss=f"{metrics['loss']:.4g}", refresh=False)
                bar.update()
                if on_step is not None:
                    on_step(self, metrics)
        for module in self._modules():
            module.eval()
        return self.history

    def _modules(self) -> list[nn.Module]:
        extra = [m for m in (self.planning_encoder, self.latent_map) if m is not None]
        return [self.encoder, self.predictor, *extra]

    def _named_modules(self) -> list[tuple[str, nn.Module]]:
        names = ("predictor", "distance", "planning_encoder", "latent_map")
        return [(n, getattr(self, n)) for n in names if getattr(self, n) is not None]

    # ---------------------------------------------------------------- checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything to resume: models, every phase's losses (target params), optimizer,
        scheduler, position, history and the global torch RNG state."""
        return {
            "approach": self.approach.name,
            "config": asdict(self.config),
            "encoder": self.encoder.state_dict(),
            "predictor": self.predictor.state_dict(),
            "distance": None if self.distance is None else self.distance.state_dict(),
            "planning_encoder": _state(self.planning_encoder),
            "latent_map": _state(self.latent_map),
            "losses": [p.losses.state_dict() for p in self.phases],
            "phase_steps": [p.steps for p in self.phases],
            "phase_index": self.phase_index,
            "step_in_phase": self.step_in_phase,
            "optimizer": None if self.done else self.optimizer.state_dict(),
            "scheduler": None if self.done else self.scheduler.state_dict(),
            "history": list(self.history),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(self.device)
            if self.device.type == "cuda"
            else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`.

        Raises:
            ValueError: the state is of another approach or other phase lengths (it would
                resume at a wrong step, or as finished); RuntimeError: of other model shapes.
        """
        if state["approach"] != self.approach.name:
            raise ValueError(
                f"checkpoint is for approach {state['approach']!r}, not {self.approach.name!r}"
            )
        saved = state.get("config", {})
        differing = [
            f"train.{k} {saved[k]} (this run: {getattr(self.config, k)})"
            for k in ("steps", "predictor_steps")
            if k in saved and saved[k] != getattr(self.config, k)
        ]
        phases = [p.steps for p in self.phases]
        if not differing and state.get("phase_steps", phases) != phases:
            differing = [f"phase lengths {state['phase_steps']} (this run: {phases})"]
        if differing:
            raise ValueError(f"the checkpoint was written with {', '.join(differing)}")
        self.encoder.load_state_dict(state["encoder"])
        self.predictor.load_state_dict(state["predictor"])
        if self.distance is not None and state["distance"] is not None:
            self.distance.load_state_dict(state["distance"])
        for name in ("planning_encoder", "latent_map"):
            module = getattr(self, name)
            if module is not None and state.get(name) is not None:
                module.load_state_dict(state[name])
        self.phase_index, self.step_in_phase = state["phase_index"], state["step_in_phase"]
        self.history = list(state["history"])
        self._start_phase()  # before loading targets: SoftUpdate's constructor re-initialises them
        for phase, losses in zip(self.phases, state["losses"], strict=True):
            phase.losses.load_state_dict(_without_unused_targets(losses, phase.losses))
        if not self.done:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["torch_rng"].cpu())
        if self.device.type == "cuda" and state.get("cuda_rng") is not None:
            torch.cuda.set_rng_state(state["cuda_rng"].cpu(), self.device)


class WindowSampler:
    """``sample()`` for :meth:`WorldModelTrainer.fit`: windows of frames from ``dataset``, or,
    in phases with ``latent_inputs``, windows of latents encoded once by the frozen encoder.

    The latents are computed when such a phase is first sampled (also after a resume) with the
    trainer's encoder as it is then; both replay buffers share ``generator``, so the windows are
    those the frame buffer would have drawn.

    Args:
        trainer: the trainer whose current phase decides.
        dataset: the offline trajectories.
        batch_size, slice_len: windows per batch and frames per window.
        generator: the sampling generator (its state is what a checkpoint stores).
        bf16: encode under bf16 autocast.
        progress: show the encoding progress.
    """

    def __init__(
        self,
        trainer: WorldModelTrainer,
        dataset: OfflineDataset,
        batch_size: int,
        slice_len: int = 17,
        generator: torch.Generator | None = None,
        bf16: bool = False,
        progress: bool = True,
    ) -> None:
        self.trainer, self.dataset = trainer, dataset
        self.batch_size, self.slice_len, self.generator = batch_size, slice_len, generator
        self.bf16, self.progress = bf16, progress
        config = trainer.config
        if config.goals == "trajectory" and trainer.value_gamma is None:
            raise ValueError(
                f"train.goals='trajectory' relabels the goals of the value loss, but"
                f" {trainer.approach.name} has none"
            )
        self.frames = dataset.replay_buffer(batch_size, slice_len, generator=generator)
        if config.goals == "trajectory":
            self.frames.append_transform(
                dataset.trajectory_goals(
                    trainer.value_gamma, config.p_trajgoal, config.p_futuregoal, generator
                )
            )
        self.latents = None  # the latent replay buffer of the current frozen-encoder phase
        self._latent_phase = None
        self.encode_seconds = 0.0  # one-off: encoding the dataset for frozen-encoder phases

    def __call__(self) -> TensorDictBase:
        phase = self.trainer.phase
        if not phase.latent_inputs:
            return self.frames.sample()
        if self._latent_phase is not phase:
            tic = time.perf_counter()
            encoded = self.dataset.encode_latents(
                phase.encoder, bf16=self.bf16, progress=self.progress
            )
            self.encode_seconds += time.perf_counter() - tic
            self.latents = encoded.replay_buffer(
                self.batch_size, self.slice_len, generator=self.generator
            )
            self._latent_phase = phase
        return self.latents.sample()
