import copy

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_jepa.models.encoders import (
    ENCODER_SIZES,
    StateEncoder,
    count_parameters,
    encoder_module,
    make_encoder,
)
from torchrl_jepa.models.predictor import Predictor, predictor_module

torch.set_num_threads(min(2, torch.get_num_threads()))

H = 64


def _pixels(*batch, channels=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(0, 256, (*batch, channels, H, H), dtype=torch.uint8, generator=g)


@pytest.fixture(scope="module")
def small():
    torch.manual_seed(0)
    return make_encoder("small").eval()


@pytest.fixture(scope="module")
def small_proprio():
    torch.manual_seed(0)
    return make_encoder("small", proprio_dim=2).eval()


# --------------------------------------------------------------------------- parameter counts


@pytest.mark.parametrize(
    "size, channels, expected, paper",
    [
        ("big", 2, 2_235_936, 2.2e6),
        ("big", 3, 2_236_224, 2.2e6),
        ("small", 2, 365_120, 365e3),
    ],
)
def test_encoder_parameter_count(size, channels, expected, paper):
    enc = make_encoder(size, in_channels=channels)
    n = count_parameters(enc)
    assert n == expected
    assert abs(n - paper) / paper < 0.10


def test_encoder_defaults_are_big():
    enc = StateEncoder()
    assert enc.widths == ENCODER_SIZES["big"]
    assert count_parameters(enc) == 2_235_936
    assert count_parameters(StateEncoder.big(3)) == 2_236_224
    assert count_parameters(StateEncoder.small()) == 365_120
    assert enc.flat_dim == 176 * 4 * 4


def test_proprio_adds_only_head_columns():
    base = count_parameters(make_encoder("small"))
    assert count_parameters(make_encoder("small", proprio_dim=2)) == base + 2 * 512


def test_predictor_parameter_count():
    n = count_parameters(Predictor())
    assert n == 1_317_888
    assert abs(n - 1.3e6) / 1.3e6 < 0.10


def test_count_parameters_trainable_only():
    pred = Predictor(latent_dim=8, hidden_dims=(16,))
    total = count_parameters(pred)
    pred.mlp[0].weight.requires_grad_(False)
    assert count_parameters(pred, trainable_only=True) == total - 16 * 10


# --------------------------------------------------------------------------- encoder behaviour


@pytest.mark.parametrize("batch", [(), (3,), (2, 3)])
def test_encoder_leading_dims(small, batch):
    with torch.no_grad():
        z = small(_pixels(*batch))
    assert z.shape == (*batch, 512)
    assert z.dtype == torch.float32


def test_encoder_leading_dims_match_flat_batch(small):
    pix = _pixels(2, 3)
    with torch.no_grad():
        z = small(pix)
        z_flat = small(pix.reshape(6, 2, H, H))
    torch.testing.assert_close(z, z_flat.reshape(2, 3, 512))


def test_big_encoder_shape():
    enc = make_encoder("big", in_channels=3).eval()
    with torch.no_grad():
        z = enc(_pixels(2, 2, channels=3))
    assert z.shape == (2, 2, 512)


def test_uint8_and_float_pixels_identical(small):
    pix = _pixels(4)
    pix_f = pix.float()
    before = pix_f.clone()
    with torch.no_grad():
        torch.testing.assert_close(small(pix), small(pix_f), rtol=0, atol=0)
    assert torch.equal(pix_f, before), "float input must not be modified in place"


def test_pixel_normalisation_buffers():
    torch.manual_seed(0)
    enc = make_encoder("small", pixel_mean=(0.5, 0.25), pixel_std=(0.25, 0.5)).eval()
    ref = copy.deepcopy(enc)
    ref.pixel_mean.zero_()
    ref.pixel_std.fill_(1.0)
    assert enc.pixel_mean.dtype == torch.float32 and "pixel_std" in enc.state_dict()
    pix = _pixels(3).float()
    mean = torch.tensor([0.5, 0.25]).view(2, 1, 1)
    std = torch.tensor([0.25, 0.5]).view(2, 1, 1)
    # ref sees pixels already normalised (and rescaled by 255): same result expected; they are
    # outside [0, 255], so ref's pixel check is switched off
    pre = (pix / 255 - mean) / std * 255
    ref._check_pixels = lambda pixels: None
    with torch.no_grad():
        torch.testing.assert_close(enc(pix), ref(pre), rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="pixel_mean must have 2 values"):
        make_encoder("small", pixel_mean=(0.5,))
    with pytest.raises(ValueError, match="pixel_std must be positive"):
        make_encoder("small", pixel_std=(1.0, 0.0))


def test_bf16_autocast_returns_float32(small):
    pix = _pixels(4)
    with torch.no_grad():
        z32 = small(pix)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            z16 = small(pix)
    assert z16.dtype == torch.float32
    assert torch.isfinite(z16).all()
    # bf16 has ~3 significant digits; the outputs must still agree closely
    rel = (z16 - z32).norm() / z32.norm()
    assert rel < 0.05


def test_bf16_autocast_predictor_and_backward():
    enc = make_encoder("small")
    pred = Predictor()
    with torch.autocast("cpu", dtype=torch.bfloat16):
        z = enc(_pixels(2, 3))
        zp = pred.rollout(z[:, 0], torch.randn(2, 2, 2))
    assert z.dtype == zp.dtype == torch.float32
    nn.functional.mse_loss(zp, z[:, 1:]).backward()
    assert enc.head.weight.grad is not None and enc.head.weight.grad.dtype == torch.float32


def test_channels_last_matches_contiguous(small):
    pix = _pixels(4)
    contiguous = copy.deepcopy(small)
    contiguous.channels_last = False
    cl = copy.deepcopy(small).to(memory_format=torch.channels_last)
    cl.channels_last = True
    assert cl.stem[0].weight.is_contiguous(memory_format=torch.channels_last)
    with torch.no_grad():
        ref = contiguous(pix)
        torch.testing.assert_close(small(pix), ref, rtol=1e-4, atol=1e-4)
        torch.testing.assert_close(cl(pix), ref, rtol=1e-4, atol=1e-4)


def test_proprio_fusion_changes_output(small_proprio):
    pix = _pixels(2, 3)
    vel = torch.zeros(2, 3, 2)
    vel2 = vel.clone()
    vel2[1, 2] = torch.tensor([0.5, -0.3])
    with torch.no_grad():
        z1 = small_proprio(pix, vel)
        z2 = small_proprio(pix, vel2)
    assert z1.shape == (2, 3, 512)
    assert not torch.allclose(z1[1, 2], z2[1, 2])
    # the other samples are untouched: the fusion is per sample
    torch.testing.assert_close(z1[0], z2[0])
    torch.testing.assert_close(z1[1, :2], z2[1, :2])


# --------------------------------------------------------------------------- encoder errors


def test_encoder_wrong_channels(small):
    with pytest.raises(
        ValueError, match=r"pixels must have shape \[\.\.\., 2, 64, 64\].*got \[4, 3"
    ):
        small(_pixels(4, channels=3))


def test_encoder_wrong_spatial_size(small):
    with pytest.raises(ValueError, match=r"\[\.\.\., 2, 64, 64\].*got \[4, 2, 32, 32\]"):
        small(torch.zeros(4, 2, 32, 32, dtype=torch.uint8))
    with pytest.raises(ValueError, match="pixels must have shape"):
        small(torch.zeros(64, 64, dtype=torch.uint8))


def test_encoder_nan_pixels(small):
    pix = _pixels(2).float()
    pix[1, 0, 5, 5] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        small(pix)


@pytest.mark.parametrize(
    "make, match",
    [
        (lambda p: p.float() / 255, r"look like float frames in \[0, 1\].*multiply by 255"),
        (lambda p: p.float() - 10, r"got float values in \[-10, 245\].*\[0, 255\]"),
        (lambda p: p.float() * 2, r"got float values in \[0, 510\]"),
        (lambda p: p.float().fill_(-0.0).sub_(1e-3), r"got float values in \[-0.001, -0.001\]"),
    ],
    ids=["unit-floats", "negative", "above-255", "all-negative"],
)
def test_encoder_rejects_float_pixels_outside_0_255(small, make, match):
    pix = _pixels(2)
    pix[0, 0, 0, 0], pix[0, 0, 0, 1] = 0, 255  # known min / max
    with pytest.raises(ValueError, match=match):
        small(make(pix))


@pytest.mark.parametrize("dtype", [torch.int64, torch.int32, torch.int16, torch.int8])
def test_encoder_rejects_non_uint8_integer_pixels(small, dtype):
    pix = torch.randint(0, 100, (2, 2, 64, 64), dtype=dtype)
    if dtype == torch.int64:
        pix[0, 0, 0, 0] = 1000
    match = rf"pixels must be uint8 or float in \[0, 255\], got {dtype}; convert with \.to\("
    with pytest.raises(TypeError, match=match):
        small(pix)
    with pytest.raises(TypeError, match="got torch.bool"):
        small(torch.zeros(2, 2, 64, 64, dtype=torch.bool))


def test_encoder_accepts_uint8_float_0_255_and_all_zero_floats(small):
    pix = _pixels(2)
    with torch.no_grad():
        z8, zf = small(pix), small(pix.float())
        zh = small(pix.to(torch.bfloat16))  # low-precision floats in [0, 255]
        z0 = small(torch.zeros(2, 2, 64, 64))  # blank frames are valid [0, 255] floats
        zmax1 = small(torch.ones(2, 2, 64, 64) * 255)
    torch.testing.assert_close(z8, zf, rtol=0, atol=0)
    for z in (zh, z0, zmax1):
        assert z.shape == (2, 512) and torch.isfinite(z).all()
    assert small(pix[:0]).shape == (0, 512)  # an empty batch has no range to check


def test_check_pixels_uint8_is_free(monkeypatch):
    """uint8 frames (the training path) cost no pass over the data."""
    from torchrl_jepa import checks

    def fail(*args, **kwargs):
        raise AssertionError("uint8 pixels must not be scanned")

    monkeypatch.setattr(checks.torch, "aminmax", fail)
    monkeypatch.setattr(checks.torch, "isfinite", fail)
    checks.check_pixels(_pixels(2))
    with pytest.raises(AssertionError):
        checks.check_pixels(_pixels(2).float())


def test_encoder_proprio_errors(small, small_proprio):
    pix = _pixels(2)
    with pytest.raises(ValueError, match=r"proprio is missing.*proprio_dim=2"):
        small_proprio(pix)
    with pytest.raises(ValueError, match=r"proprio must have shape \[2, 2\].*got \[2, 3\]"):
        small_proprio(pix, torch.zeros(2, 3))
    with pytest.raises(ValueError, match=r"proprio must have shape \[2, 2\].*got \[3, 2\]"):
        small_proprio(pix, torch.zeros(3, 2))
    with pytest.raises(ValueError, match="proprio_dim=0"):
        small(pix, torch.zeros(2, 2))


def test_make_encoder_unknown_size():
    with pytest.raises(ValueError, match="size must be one of"):
        make_encoder("huge")


# --------------------------------------------------------------------------- predictor


def test_predictor_shapes_and_dtype():
    pred = Predictor()
    z, a = torch.randn(2, 3, 512), torch.randn(2, 3, 2)
    out = pred(z, a)
    assert out.shape == (2, 3, 512) and out.dtype == torch.float32


def test_predictor_residual_form():
    torch.manual_seed(0)
    pred = Predictor(latent_dim=16, hidden_dims=(32,), residual=True)
    z, a = torch.randn(5, 16), torch.randn(5, 2)
    torch.testing.assert_close(pred(z, a), z + pred.mlp(torch.cat([z, a], -1)))
    plain = Predictor(latent_dim=16, hidden_dims=(32,), residual=False)
    plain.load_state_dict(pred.state_dict())
    torch.testing.assert_close(plain(z, a), pred.mlp(torch.cat([z, a], -1)))


@pytest.mark.parametrize("residual", [False, True])
def test_rollout_equals_repeated_forward(residual):
    torch.manual_seed(0)
    pred = Predictor(latent_dim=32, hidden_dims=(64, 32), residual=residual)
    z0, actions = torch.randn(4, 32), torch.randn(4, 5, 2)
    out = pred.rollout(z0, actions)
    assert out.shape == (4, 5, 32)
    z = z0
    for t in range(5):
        z = pred(z, actions[:, t])
        torch.testing.assert_close(out[:, t], z)
    assert pred.rollout(z0, actions[:, :0]).shape == (4, 0, 32)


def test_predictor_custom_action_encoder():
    class ActionMLP(nn.Module):
        out_dim = 8

        def __init__(self):
            super().__init__()
            self.net = nn.Linear(2, 8)

        def forward(self, a):
            return self.net(a)

    pred = Predictor(latent_dim=16, hidden_dims=(32,), action_encoder=ActionMLP())
    assert pred.mlp[0].in_features == 24
    assert pred(torch.randn(3, 16), torch.randn(3, 2)).shape == (3, 16)
    pred2 = Predictor(latent_dim=16, action_encoder=nn.Linear(2, 4), action_embed_dim=4)
    assert pred2.mlp[0].in_features == 20
    with pytest.raises(ValueError, match="action_embed_dim is required"):
        Predictor(latent_dim=16, action_encoder=nn.Linear(2, 4))


def test_predictor_errors():
    pred = Predictor(latent_dim=16, hidden_dims=(32,))
    with pytest.raises(
        ValueError, match=r"action must have shape \[\.\.\., 2\], got \[\.\.\., 3\]"
    ):
        pred(torch.randn(4, 16), torch.randn(4, 3))
    with pytest.raises(ValueError, match=r"z must have shape \[\.\.\., 16\], got \[\.\.\., 15\]"):
        pred(torch.randn(4, 15), torch.randn(4, 2))
    with pytest.raises(ValueError, match="must share leading dims"):
        pred(torch.randn(4, 16), torch.randn(5, 2))
    with pytest.raises(ValueError, match="must share leading dims"):
        pred.rollout(torch.randn(4, 16), torch.randn(3, 5, 2))
    with pytest.raises(ValueError, match=r"action must have shape \[\.\.\., 2\]"):
        pred.rollout(torch.randn(4, 16), torch.randn(4, 5, 3))


# --------------------------------------------------------------------------- gradients


def test_gradients_reach_all_parameters():
    torch.manual_seed(0)
    enc = make_encoder("small", proprio_dim=2)
    pred = Predictor()
    pix, vel = _pixels(2, 4), torch.randn(2, 4, 2)
    z = enc(pix, vel)
    zp = pred.rollout(z[:, 0], torch.randn(2, 3, 2))
    (nn.functional.mse_loss(zp, z[:, 1:]) + z.pow(2).mean()).backward()
    for name, p in [*enc.named_parameters(), *pred.named_parameters()]:
        assert p.grad is not None, name
        assert p.grad.abs().sum() > 0, name


def test_big_encoder_gradients():
    enc = make_encoder("big")
    enc(_pixels(2)).sum().backward()
    missing = [n for n, p in enc.named_parameters() if p.grad is None or not p.grad.any()]
    assert not missing


# --------------------------------------------------------------------------- tensordict modules


def test_encoder_module_with_velocity(small_proprio):
    module = encoder_module(small_proprio, in_keys=("pixels", "velocity"))
    td = TensorDict({"pixels": _pixels(2, 3), "velocity": torch.zeros(2, 3, 2)}, batch_size=[2, 3])
    with torch.no_grad():
        out = module(td)
    assert out["latent"].shape == (2, 3, 512)
    with torch.no_grad():
        torch.testing.assert_close(out["latent"], small_proprio(td["pixels"], td["velocity"]))
    with pytest.raises(ValueError, match="in_keys must hold 2 key"):
        encoder_module(small_proprio)


def test_encoder_module_nested_out_key(small):
    module = encoder_module(small, in_keys=[("next", "pixels")], out_key=("next", "latent"))
    td = TensorDict({("next", "pixels"): _pixels(2)}, batch_size=[2])
    with torch.no_grad():
        assert module(td)["next", "latent"].shape == (2, 512)


def test_predictor_module():
    pred = Predictor(latent_dim=16, hidden_dims=(32,))
    module = predictor_module(pred)
    td = TensorDict({"latent": torch.randn(4, 16), "action": torch.randn(4, 2)}, batch_size=[4])
    out = module(td)
    torch.testing.assert_close(out["next", "latent"], pred(td["latent"], td["action"]))
    with pytest.raises(ValueError, match="in_keys must be"):
        predictor_module(pred, in_keys=("latent",))
