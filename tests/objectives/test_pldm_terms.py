"""PLDM's extra encoder terms: VCReg over time (std_t, sim_t) and the inverse-dynamics head."""

import pytest
import torch
from helpers import with_latent
from tensordict import TensorDict

from torchrl_jepa.objectives import InverseDynamicsLoss, VCRegLoss
from torchrl_jepa.objectives.vcreg import temporal_terms


class Identity(torch.nn.Module):
    latent_dim = 2
    proprio_dim = 0

    def forward(self, pixels):
        return pixels


def test_temporal_terms_values():
    still = torch.zeros(3, 5, 4)
    std_t, sim_t = temporal_terms(still)
    assert std_t == pytest.approx(1 - 1e-2, abs=1e-6) and sim_t == 0
    t = torch.arange(5.0)[None, :, None].expand(3, 5, 4)
    moving = 2.0 * t  # frames 1..4: values 2, 4, 6, 8, std > 1
    std_t, sim_t = temporal_terms(moving)
    assert std_t == 0 and sim_t == pytest.approx(4.0)
    with pytest.raises(ValueError, match="T\\+1 >= 3"):
        temporal_terms(torch.zeros(2, 2, 4))


def test_vcreg_emits_the_terms_over_time_only_when_weighted():
    z = torch.randn(8, 5, 16, requires_grad=True)
    td = TensorDict({"latent": z}, batch_size=[8, 5])
    plain = with_latent(VCRegLoss(Identity()))(td)
    assert "loss_vcreg_std_t" not in plain.keys() and "loss_vcreg_sim_t" not in plain.keys()
    out = with_latent(VCRegLoss(Identity(), std_t_coeff=0.5, sim_t_coeff=2.0))(td)
    std_t, sim_t = temporal_terms(z)
    assert out["loss_vcreg_std_t"].item() == pytest.approx(0.5 * std_t.item())
    assert out["loss_vcreg_sim_t"].item() == pytest.approx(2.0 * sim_t.item())
    torch.testing.assert_close(out["loss_vcreg_std"], plain["loss_vcreg_std"])
    with pytest.raises(ValueError, match="sim_t_coeff must be a finite number >= 0"):
        with_latent(VCRegLoss(Identity(), sim_t_coeff=-1))


def _walk(batch=64, frames=9, seed=0):
    g = torch.Generator().manual_seed(seed)
    actions = torch.randn(batch, frames, 2, generator=g)
    positions = torch.cumsum(actions, dim=1) - actions  # z_{t+1} - z_t = a_t
    return TensorDict({"pixels": positions, "action": actions}, batch_size=[batch, frames])


def test_idm_head_is_fixed_by_default_and_gradients_reach_the_encoder():
    loss = with_latent(InverseDynamicsLoss(Identity(), latent_dim=2, hidden=32, coeff=2.0))
    assert not any(p.requires_grad for p in loss.head.parameters())
    z = torch.randn(4, 6, 2, requires_grad=True)
    td = TensorDict({"latent": z, "action": torch.randn(4, 6, 2)}, batch_size=[4, 6])
    out = loss(td)
    assert out["loss_idm"].item() == pytest.approx(2.0 * out["idm_mse"].item())
    out["loss_idm"].backward()
    assert z.grad is not None and z.grad[:, :-1].abs().sum() > 0
    with pytest.raises(KeyError, match="needs the actions 'action'"):
        loss(TensorDict({"latent": z.detach()}, batch_size=[4, 6]))


def test_a_trained_idm_head_recovers_the_actions_of_a_walk():
    """z_{t+1} - z_t = a_t: a trainable head learns the inverse dynamics (MSE -> ~0)."""
    torch.manual_seed(0)
    loss = with_latent(
        InverseDynamicsLoss(Identity(), latent_dim=2, hidden=64, train_head=True, coeff=1.0)
    )
    opt = torch.optim.Adam(loss.head.parameters(), lr=3e-3)
    first = None
    for step in range(600):
        out = loss(_walk(seed=step))
        first = first if first is not None else out["idm_mse"].item()
        opt.zero_grad()
        out["loss_idm"].backward()
        opt.step()
    held_out = loss(_walk(seed=10_000))["idm_mse"].item()
    print(f"IDM MSE: {first:.3f} -> {held_out:.4f}")
    assert first > 1.0 and held_out < 0.05 * first


def test_trainer_adds_the_pldm_terms_and_keeps_the_idm_head_fixed():
    from torchrl_jepa import Predictor, TrainConfig, WorldModelTrainer, get_approach, make_encoder

    torch.manual_seed(0)
    encoder = make_encoder("tiny", latent_dim=32)
    predictor = Predictor(32, 2, hidden_dims=(32,))
    config = TrainConfig(
        steps=2,
        optim={"warmup_steps": 0},
        loss={"vcreg": {"std_t_coeff": 0.245, "sim_t_coeff": 0.742}, "idm": {"coeff": 1.07}},
    )
    trainer = WorldModelTrainer(get_approach("pred_VCReg"), encoder, predictor, None, config)
    idm = trainer.phases[0].losses["idm"]
    head = [p.clone() for p in idm.head.parameters()]
    batch = TensorDict(
        {
            "pixels": torch.randint(0, 256, (4, 5, 2, 64, 64), dtype=torch.uint8),
            "action": torch.randn(4, 5, 2),
            "episode": torch.arange(4)[:, None].expand(4, 5),
            "step": torch.arange(5).expand(4, 5),
        },
        batch_size=[4, 5],
    )
    metrics = trainer.train_step(batch)
    for key in ("loss_idm", "loss_vcreg_std_t", "loss_vcreg_sim_t", "loss_vcreg_std", "loss_pred"):
        assert key in metrics, key
    assert all(torch.equal(a, b) for a, b in zip(head, idm.head.parameters(), strict=True))
