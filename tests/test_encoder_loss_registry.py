"""An encoder loss is declared once: one registry entry (name, settings block, factory) that the
approach table validates against and the trainer builds from."""

from dataclasses import dataclass

import pytest
import torch
from tensordict import TensorDict

from torchrl_jepa.approaches import Approach
from torchrl_jepa.models import Predictor, StateEncoder
from torchrl_jepa.objectives.common import WindowKeys, WindowLoss
from torchrl_jepa.objectives.registry import ENCODER_LOSSES, EncoderLoss, register_encoder_loss
from torchrl_jepa.training import TrainConfig, WindowSampler, WorldModelTrainer


@dataclass
class SlownessSettings:
    coeff: float = 1.0


class SlownessLoss(WindowLoss):
    """A toy loss: successive latents of a window stay close."""

    @dataclass
    class _AcceptedKeys(WindowKeys):
        pass

    default_keys = _AcceptedKeys
    out_keys = ["loss_slowness"]

    def __init__(self, encoder, coeff):
        super().__init__()
        self._init_encoder(encoder, target=False)
        self.coeff = coeff

    def forward(self, td):
        z = self.online_latents(td).float()
        return TensorDict({"loss_slowness": self.coeff * (z[:, 1:] - z[:, :-1]).pow(2).mean()})


def test_a_toy_encoder_loss_registered_in_one_place_trains_an_approach(tiny_ws):
    register_encoder_loss(  # the one place: name, settings block, factory
        EncoderLoss(
            "slowness",
            SlownessSettings,
            lambda s, ctx: SlownessLoss(ctx.encoder, s.coeff),
        )
    )
    try:
        approach = Approach("Slow", ("slowness",), sep=True)
        config = TrainConfig(steps=2, batch_size=4, loss={"slowness": {"coeff": 0.5}})
        assert config.loss.slowness == SlownessSettings(coeff=0.5)
        torch.manual_seed(0)
        encoder = StateEncoder(in_channels=2, widths=(8, 8, 8, 8), latent_dim=16)
        trainer = WorldModelTrainer(
            approach, encoder, Predictor(16, hidden_dims=(16,)), None, config
        )
        assert trainer.phases[0].losses["slowness"].coeff == 0.5
        sampler = WindowSampler(trainer, tiny_ws, 4, slice_len=5, generator=torch.Generator())
        before = [p.clone() for p in encoder.parameters()]
        while not trainer.done:
            logs = trainer.train_step(sampler())
        assert "loss_slowness" in trainer.history[0] and logs
        assert any(not torch.equal(a, b) for a, b in zip(before, encoder.parameters(), strict=True))
        with pytest.raises(ValueError, match=r"loss.slowness has no key 'coef'"):
            TrainConfig(loss={"slowness": {"coef": 1.0}})
    finally:
        del ENCODER_LOSSES["slowness"]
    with pytest.raises(ValueError, match=r"unknown encoder losses \['slowness'\]"):
        Approach("Slow", ("slowness",), sep=True)
    with pytest.raises(ValueError, match=r"loss has no key 'slowness'"):
        TrainConfig(loss={"slowness": {}})


def test_a_taken_or_settings_less_loss_is_refused():
    with pytest.raises(ValueError, match="'value' is taken"):
        register_encoder_loss(EncoderLoss("value", SlownessSettings, lambda s, ctx: None))
    with pytest.raises(TypeError, match="settings must be a dataclass"):
        register_encoder_loss(EncoderLoss("toy", dict, lambda s, ctx: None))
