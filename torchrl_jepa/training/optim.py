"""A phase's optimiser: Adam over what the phase trains, the warm-up + cosine schedule, and the
target-network updaters of its losses."""

from __future__ import annotations

import functools

import torch
from torchrl.objectives import HardUpdate, SoftUpdate, TargetNetUpdater

from torchrl_jepa.training.config import TrainConfig, lr_factor
from torchrl_jepa.training.phases import Phase


def trained_parameters(phase: Phase) -> list[torch.nn.Parameter]:
    """The parameters of the phase's losses, once each, less those of its frozen modules."""
    frozen = {id(p) for m in phase.frozen for p in m.parameters()}
    params: dict[int, torch.nn.Parameter] = {}
    for loss in phase.losses.values():
        for p in loss.parameters():
            if id(p) not in frozen:
                params.setdefault(id(p), p)
    return list(params.values())


def make_optimizer(
    phase: Phase, config: TrainConfig
) -> tuple[torch.optim.Optimizer, torch.optim.lr_scheduler.LRScheduler, list[TargetNetUpdater]]:
    """``(optimizer, scheduler, target_updaters)`` of one phase: Adam at the schedule's peak
    learning rate, a per-step :func:`~torchrl_jepa.training.config.lr_factor` schedule, and one
    updater per loss with a target network (τ = 1: a copy after every step, i.e. a stop-gradient;
    τ < 1: an EMA)."""
    settings = config.optimizer_settings(phase.steps)
    optimizer = torch.optim.Adam(
        trained_parameters(phase), lr=settings.peak_lr, weight_decay=settings.weight_decay
    )
    factor = functools.partial(
        lr_factor,
        total=phase.steps,
        warmup=settings.warmup_steps,
        min_fraction=settings.min_lr_fraction,
    )
    scheduler = torch.optim.lr_scheduler.LambdaLR(optimizer, factor)
    updaters = []
    for name, loss in phase.losses.items():
        if any(buffer.startswith("target_") for buffer, _ in loss.named_buffers()):
            tau = phase.target_taus[name]
            updaters.append(
                HardUpdate(loss, value_network_update_interval=1)
                if tau >= 1
                else SoftUpdate(loss, tau=tau)
            )
    return optimizer, scheduler, updaters
