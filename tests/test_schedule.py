"""The optimiser schedules: ours (cosine) and PLDM's, as values at a few steps, and the trainer
using them."""

import math

import pytest
import torch

from torchrl_jepa import Predictor, TrainConfig, WorldModelTrainer, get_approach, make_encoder


def test_pldm_schedule_values():
    opt = TrainConfig(batch_size=64, optim={"schedule": "pldm", "lr": 0.0028}).optimizer_settings(
        1000
    )
    peak = 0.0028 * 64 / 256  # 7e-4: PLDM's base_lr scaled by batch / 256
    assert opt.peak_lr == pytest.approx(7e-4)
    assert (opt.warmup_steps, opt.weight_decay, opt.grad_clip) == (100, 1e-6, None)
    assert opt.lr(0, 1000) == pytest.approx(peak / 100)  # linear warm-up over 10 %
    assert opt.lr(49, 1000) == pytest.approx(peak / 2)
    assert opt.lr(99, 1000) == pytest.approx(peak)
    mid = 100 + 450  # halfway through the cosine: (1e-3 + (1 - 1e-3) / 2) of the peak
    assert opt.lr(mid, 1000) == pytest.approx(peak * (1e-3 + (1 - 1e-3) * 0.5))
    assert opt.lr(1000, 1000) == pytest.approx(peak * 1e-3)


def test_cosine_schedule_values():
    opt = TrainConfig(
        optim={"lr": 0.0028, "warmup_steps": 50, "grad_clip": 1.0}
    ).optimizer_settings(300)
    assert (opt.peak_lr, opt.warmup_steps, opt.min_lr_fraction, opt.grad_clip) == (
        0.0028,
        50,
        0.0,
        1.0,
    )
    assert opt.lr(0, 300) == pytest.approx(0.0028 / 50)
    assert opt.lr(49, 300) == pytest.approx(0.0028)
    assert opt.lr(175, 300) == pytest.approx(0.0028 * 0.5 * (1 + math.cos(math.pi * 0.5)))
    assert opt.lr(300, 300) == pytest.approx(0.0)
    short = TrainConfig(optim={"warmup_steps": 50}).optimizer_settings(20)
    assert short.warmup_steps == 20, "warm-up never exceeds the phase"
    with pytest.raises(ValueError, match="schedule must be one of"):
        TrainConfig(optim={"schedule": "linear"})


def test_trainer_follows_the_pldm_schedule():
    torch.manual_seed(0)
    config = TrainConfig(steps=10, batch_size=64, optim={"schedule": "pldm", "lr": 0.0028})
    trainer = WorldModelTrainer(
        get_approach("pred_VCReg"),
        make_encoder("tiny", latent_dim=16),
        Predictor(16, 2, (16,)),
        None,
        config,
    )
    group = trainer.optimizer.param_groups[0]
    assert group["weight_decay"] == 1e-6 and trainer.grad_clip is None
    assert group["lr"] == pytest.approx(7e-4 / 1)  # warm-up of int(0.1 * 10) = 1 step
    with pytest.raises(ValueError, match="goals='trajectory' relabels the goals of the value loss"):
        from torchrl_jepa.training import WindowSampler

        WindowSampler(
            WorldModelTrainer(
                get_approach("pred_VCReg"),
                make_encoder("tiny", latent_dim=16),
                Predictor(16, 2, (16,)),
                None,
                TrainConfig(loss={"value": {"goals": "trajectory"}}),
            ),
            dataset=None,
            batch_size=2,
        )
