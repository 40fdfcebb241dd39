"""Tests of VCRegLoss, in the style of TorchRL's test/objectives/test_iql.py."""

import pytest
import torch
from helpers import check_td_steady, with_latent
from tensordict import TensorDict
from torch import nn

from torchrl_jepa.models.encoders import StateEncoder
from torchrl_jepa.objectives.vcreg import VCRegLoss, vcreg_terms

torch.set_num_threads(min(2, torch.get_num_threads()))

OBS, LATENT = 6, 4


class ToyEncoder(nn.Module):
    def __init__(self, obs_dim=OBS, latent_dim=LATENT):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, 16), nn.Tanh(), nn.Linear(16, latent_dim))

    def forward(self, pixels):
        return self.net(pixels)


def toy_window(batch=5, frames=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(
        pixels=torch.randn(batch, frames, OBS, generator=g),
        action=torch.randn(batch, frames, 2, generator=g),
        batch_size=[batch, frames],
    )


def make_loss(seed=0, **kwargs):
    torch.manual_seed(seed)
    return with_latent(VCRegLoss(ToyEncoder(), **kwargs))


def manual_vcreg(z, over, pairs=False):
    """Loop-based reference: (std term, cov term, mean std) of z [B, T+1, D]."""
    groups = (
        [z[:, t] for t in range(z.shape[1])] if over == "batch" else [z.reshape(-1, z.shape[-1])]
    )
    stds, covs, raw = [], [], []
    for x in groups:
        d = x.shape[1]
        var = x.var(0)  # unbiased
        stds.append(torch.relu(1 - torch.sqrt(var + 1e-4)).mean())
        c = torch.cov(x.T)
        off = sum(c[i, j] ** 2 for i in range(d) for j in range(d) if i != j)
        covs.append(off / (d * (d - 1) if pairs else d))
        raw.append(var.sqrt().mean())
    return torch.stack(stds).mean(), torch.stack(covs).mean(), torch.stack(raw).mean()


def test_defaults_are_pldm_wall():
    loss = make_loss()
    assert loss.std_coeff == 3.0 and loss.cov_coeff == 6.9238
    assert loss.over == "batch" and loss.reduction == "mean"
    assert loss.cov_normalization == "dim_pairs"
    assert not loss.has_target


@pytest.mark.parametrize("over", ["batch", "batch_time"])
def test_outputs_and_input_unchanged(over):
    loss = make_loss(over=over)
    td = toy_window()
    with check_td_steady(td):
        out = loss(td)
    assert set(out.keys()) == set(loss.out_keys)
    for key in loss.out_keys:
        assert out[key].shape == () and out[key].dtype == torch.float32
        assert torch.isfinite(out[key])
    assert out["loss_vcreg_std"].requires_grad and out["loss_vcreg_cov"].requires_grad
    assert not out["latent_std"].requires_grad
    assert loss.in_keys == ["pixels"]


@pytest.mark.parametrize("over", ["batch", "batch_time"])
@pytest.mark.parametrize("pairs", [False, True])
def test_matches_manual_formula(over, pairs):
    g = torch.Generator().manual_seed(0)
    z = 0.7 * torch.randn(6, 3, LATENT, generator=g) + torch.randn(LATENT, generator=g)
    z[..., 1] += 0.5 * z[..., 0]  # some correlation
    loss = make_loss(
        std_coeff=2.0,
        cov_coeff=5.0,
        over=over,
        cov_normalization="dim_pairs" if pairs else "dim",
    )
    out = loss(TensorDict(latent=z, batch_size=[6, 3]))
    std, cov, raw = manual_vcreg(z, over, pairs)
    assert std > 0 and cov > 0
    torch.testing.assert_close(out["loss_vcreg_std"], 2.0 * std)
    torch.testing.assert_close(out["loss_vcreg_cov"], 5.0 * cov)
    torch.testing.assert_close(out["latent_std"], raw)


def test_limits():
    # collapsed latents: the hinge is 1 - sqrt(eps) per dim, no covariance
    z = torch.ones(8, 2, LATENT)
    std, cov, raw = vcreg_terms(z)
    torch.testing.assert_close(std, torch.full((2,), 1 - 1e-2))
    torch.testing.assert_close(cov, torch.zeros(2))
    torch.testing.assert_close(raw, torch.zeros(2, LATENT))
    # wide independent latents: no hinge; cov of a diagonal matrix is 0
    z = torch.tensor([[10.0, 0.0], [-10.0, 0.0], [0.0, 10.0], [0.0, -10.0]])[:, None]
    std, cov, _ = vcreg_terms(z)
    assert std.item() == 0.0 and cov.abs().item() < 1e-6
    # D = 1: no off-diagonal term
    assert vcreg_terms(torch.randn(5, 2, 1), cov_normalization="dim_pairs")[1].eq(0).all()


def test_float32_under_autocast():
    g = torch.Generator().manual_seed(0)
    z = torch.randn(16, 2, LATENT, generator=g)
    loss = make_loss()
    ref = loss(TensorDict(latent=z, batch_size=[16, 2]))
    low = z.to(torch.bfloat16)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = loss(TensorDict(latent=low, batch_size=[16, 2]))
    ref_low = loss(TensorDict(latent=low.float(), batch_size=[16, 2]))
    for key in loss.out_keys:
        assert out[key].dtype == torch.float32
        torch.testing.assert_close(out[key], ref_low[key])
        torch.testing.assert_close(out[key], ref[key], rtol=0.05, atol=0.02)


def test_grad_reaches_encoder_only():
    loss = make_loss()
    params = list(loss.parameters())
    assert {id(p) for p in params} == {id(p) for p in loss.encoder.parameters()}
    out = loss(toy_window())
    (out["loss_vcreg_std"] + out["loss_vcreg_cov"]).backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in params)
    for key in ("loss_vcreg_std", "loss_vcreg_cov"):
        loss.zero_grad()
        loss(toy_window())[key].backward()
        assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in params), key


def test_given_latent_gets_gradient():
    loss = make_loss()
    latent = torch.randn(5, 3, LATENT, requires_grad=True)
    out = loss(TensorDict(latent=latent, batch_size=[5, 3]))
    (out["loss_vcreg_std"] + out["loss_vcreg_cov"]).backward()
    assert latent.grad is not None and latent.grad.abs().sum() > 0
    assert all(p.grad is None for p in loss.encoder.parameters())


@pytest.mark.parametrize("over, none_shape", [("batch", (3,)), ("batch_time", ())])
def test_reduction_consistent(over, none_shape):
    td = toy_window()
    none = make_loss(over=over, reduction="none")(td)
    mean = make_loss(over=over, reduction="mean")(td)
    total = make_loss(over=over, reduction="sum")(td)
    for key in ("loss_vcreg_std", "loss_vcreg_cov"):
        assert none[key].shape == none_shape and mean[key].shape == total[key].shape == ()
        torch.testing.assert_close(none[key].mean(), mean[key])
        torch.testing.assert_close(none[key].sum(), total[key])
    torch.testing.assert_close(none["latent_std"], mean["latent_std"])


def test_one_frame_window_is_fine():
    out = make_loss()(toy_window(frames=1))
    assert torch.isfinite(out["loss_vcreg_std"]) and torch.isfinite(out["loss_vcreg_cov"])


def test_set_keys_and_state_dict():
    loss = make_loss()
    td = toy_window()
    ref = loss(td)
    loss.set_keys(pixels=("obs", "image"))
    assert loss.in_keys == [("obs", "image")]
    renamed = TensorDict({("obs", "image"): td["pixels"]}, batch_size=td.batch_size)
    torch.testing.assert_close(loss(renamed)["loss_vcreg_cov"], ref["loss_vcreg_cov"])
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(action="act")
    loss.set_keys(pixels=None)
    assert loss.tensor_keys.pixels == "pixels"

    state = loss.state_dict()
    assert not any("target" in k for k in state)
    other = make_loss(seed=1)
    other.load_state_dict(state)
    for key in loss.out_keys:
        torch.testing.assert_close(other(td)[key], ref[key])


def test_bad_inputs():
    with pytest.raises(ValueError, match=r"over must be one of \('batch', 'batch_time'\)"):
        make_loss(over="time")
    with pytest.raises(ValueError, match="std_coeff"):
        make_loss(std_coeff=-1.0)
    with pytest.raises(ValueError, match="cov_coeff"):
        make_loss(cov_coeff=float("nan"))
    with pytest.raises(ValueError, match="cov_normalization"):
        make_loss(cov_normalization="pairs")
    with pytest.raises(ValueError, match="reduction"):
        make_loss(reduction="max")
    loss = make_loss()
    with pytest.raises(ValueError, match="at least 2 samples"):
        loss(toy_window(batch=1))
    assert torch.isfinite(make_loss(over="batch_time")(toy_window(batch=1))["loss_vcreg_std"])
    td = toy_window()
    td["pixels"][0, 0, 0] = float("inf")
    with pytest.raises(ValueError, match="NaN or inf"):
        loss(td)
    with pytest.raises(ValueError, match="batch_size"):
        loss(toy_window()[0])
    with pytest.raises(ValueError, match=r"\[B, T\+1, D\]"):
        vcreg_terms(torch.randn(4, LATENT))


def test_real_window_small_encoder(window):
    torch.manual_seed(0)
    encoder = StateEncoder.small()
    loss = with_latent(VCRegLoss(encoder, over="batch_time"))
    with check_td_steady(window):
        out = loss(window)
    (out["loss_vcreg_std"] + out["loss_vcreg_cov"]).backward()
    assert all(torch.isfinite(out[k]) for k in loss.out_keys)
    assert all(p.grad is not None for p in encoder.parameters())
    assert encoder.head.weight.grad.abs().sum() > 0
