"""Tests of the baseline encoder losses ContrastiveLoss and RegressiveLoss (paper §3.1)."""

from __future__ import annotations

import math

import pytest
import torch
from helpers import with_latent
from tensordict import TensorDict
from torch import nn

from torchrl_jepa.models.encoders import StateEncoder
from torchrl_jepa.objectives.contrastive import ContrastiveLoss
from torchrl_jepa.objectives.regressive import RegressiveLoss, safe_norm

torch.set_num_threads(min(2, torch.get_num_threads()))

LOSSES = {
    "contrastive": (ContrastiveLoss, "loss_contrastive"),
    "regressive": (RegressiveLoss, "loss_regressive"),
}


class FlatEncoder(nn.Module):
    """A tiny encoder: flatten the last ``in_ndim`` dims of float(pixels) / scale, then a Linear."""

    def __init__(self, in_features: int, out_features: int, in_ndim: int = 1, scale=1.0) -> None:
        super().__init__()
        self.in_ndim, self.scale = in_ndim, scale
        self.linear = nn.Linear(in_features, out_features)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.linear(pixels.float().flatten(-self.in_ndim) / self.scale)


def _pixel_encoder(seed: int = 0) -> FlatEncoder:
    torch.manual_seed(seed)
    return FlatEncoder(2 * 64 * 64, 8, in_ndim=3, scale=255.0)


def _latent_td(z: torch.Tensor, episode=None, step=None) -> TensorDict:
    """A [B, T+1] window holding only precomputed latents and its (episode, step) index."""
    B, T1, _ = z.shape
    if episode is None:
        episode = torch.arange(B).unsqueeze(1).expand(B, T1)
    if step is None:
        step = torch.arange(T1).expand(B, T1)
    return TensorDict(
        latent=z, episode=torch.as_tensor(episode), step=torch.as_tensor(step), batch_size=[B, T1]
    )


def _unchanged(td: TensorDict, before: TensorDict) -> bool:
    return set(td.keys(True, True)) == set(before.keys(True, True)) and bool((td == before).all())


# --------------------------------------------------------------------------- hand computations


def _sim(a: list[float], b: list[float], similarity: str) -> float:
    if similarity == "neg_sq_dist":
        return -sum((x - y) ** 2 for x, y in zip(a, b, strict=True))
    dot = sum(x * y for x, y in zip(a, b, strict=True))
    return dot / (math.sqrt(sum(x * x for x in a)) * math.sqrt(sum(y * y for y in b)))


def _dist(a: list[float], b: list[float]) -> float:
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b, strict=True)))


def _infonce_by_hand(
    z, episode, step, similarity="neg_sq_dist", temperature=1.0, exclude_predecessor=True
):
    """Per-anchor InfoNCE losses [B][T] and diagnostics, with explicit Python loops."""
    z, episode, step = z.tolist(), episode.tolist(), step.tolist()
    B, T1 = len(z), len(z[0])
    frames = [(b, t) for b in range(B) for t in range(T1)]
    losses, pos_d, neg_d, hits = [], [], [], []
    for b in range(B):
        row = []
        for t in range(T1 - 1):
            anchor_state = (episode[b][t], step[b][t])
            positive_state = (episode[b][t + 1], step[b][t + 1])
            predecessor_state = (episode[b][t], step[b][t] - 1)
            pos_logit = _sim(z[b][t], z[b][t + 1], similarity) / temperature
            neg_logits = []
            for c in frames:
                state = (episode[c[0]][c[1]], step[c[0]][c[1]])
                if c == (b, t + 1) or state in (anchor_state, positive_state):
                    continue
                if exclude_predecessor and state == predecessor_state:
                    continue
                neg_logits.append(_sim(z[b][t], z[c[0]][c[1]], similarity) / temperature)
                neg_d.append(_dist(z[b][t], z[c[0]][c[1]]))
            denominator = math.exp(pos_logit) + sum(math.exp(x) for x in neg_logits)
            row.append(math.log(denominator) - pos_logit)
            pos_d.append(_dist(z[b][t], z[b][t + 1]))
            hits.append(all(pos_logit > x for x in neg_logits))
        losses.append(row)
    return {
        "losses": losses,
        "positive_distance": sum(pos_d) / len(pos_d),
        "negative_distance": sum(neg_d) / len(neg_d) if neg_d else math.nan,
        "accuracy": sum(hits) / len(hits),
    }


def _regressive_by_hand(z, target_distance=1.0):
    z = z.tolist()
    losses, dists = [], []
    for window in z:
        row = []
        for t in range(len(window) - 1):
            d = _dist(window[t], window[t + 1])
            row.append((d - target_distance) ** 2)
            dists.append(d)
        losses.append(row)
    return losses, sum(dists) / len(dists)


# --------------------------------------------------------------------------- real window


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_real_window_forward_backward(window, name):
    cls, loss_key = LOSSES[name]
    torch.manual_seed(0)
    encoder = StateEncoder.small(latent_dim=64)
    encoder_param_ids = {id(p) for p in encoder.parameters()}
    loss_fn = cls(encoder)
    assert {id(p) for p in loss_fn.parameters()} == encoder_param_ids
    before = window.clone()
    out = loss_fn(window)
    assert _unchanged(window, before)
    assert set(out.keys()) == set(loss_fn.out_keys)
    loss = out[loss_key]
    assert loss.shape == () and loss.dtype == torch.float32 and torch.isfinite(loss)
    for key in loss_fn.out_keys:
        if key != loss_key:
            assert not out[key].requires_grad and torch.isfinite(out[key])
    loss.backward()
    params = list(loss_fn.parameters())
    assert len({id(p) for p in params}) == len(params)
    assert not any(n.startswith("target_") for n, _ in loss_fn.named_parameters())
    for n, p in loss_fn.named_parameters():
        assert p.grad is not None and p.grad.abs().sum() > 0, n


def test_losses_share_one_encoder():
    encoder = FlatEncoder(3, 2)
    ids = {id(p) for p in encoder.parameters()}
    a, b = with_latent(ContrastiveLoss(encoder)), with_latent(RegressiveLoss(encoder))
    assert {id(p) for p in a.parameters()} == ids == {id(p) for p in b.parameters()}


# --------------------------------------------------------------------------- keys


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_set_keys(window, name):
    cls, loss_key = LOSSES[name]
    loss_fn = cls(_pixel_encoder())
    expected = loss_fn(window)[loss_key]

    renamed = window.clone()
    renamed.rename_key_("pixels", "obs")
    renamed.rename_key_("episode", "traj")
    renamed.rename_key_("step", ("meta", "t"))
    with pytest.raises(KeyError):
        loss_fn(renamed)
    if cls is ContrastiveLoss:
        loss_fn.set_keys(pixels="obs", episode="traj", step=("meta", "t"))
        assert loss_fn.in_keys == ["obs", "traj", ("meta", "t")]
    else:
        loss_fn.set_keys(pixels="obs")
        assert loss_fn.in_keys == ["obs"]
    torch.testing.assert_close(loss_fn(renamed)[loss_key], expected)

    loss_fn.set_keys(pixels=None)  # back to the default
    assert loss_fn.tensor_keys.pixels == "pixels"
    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss_fn.set_keys(observation="obs")


def test_default_keys():
    for cls, _ in LOSSES.values():
        keys = cls(FlatEncoder(3, 2)).tensor_keys  # precomputed latents are opt-in
        assert (keys.pixels, keys.proprio, keys.latent) == ("pixels", "velocity", None)
    keys = with_latent(ContrastiveLoss(FlatEncoder(3, 2))).tensor_keys
    assert (keys.episode, keys.step) == ("episode", "step")
    proprio = with_latent(ContrastiveLoss(StateEncoder.small(proprio_dim=2, latent_dim=8)))
    assert proprio.in_keys == ["pixels", "velocity", "episode", "step"]


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_latent_key_replaces_the_encoder(name):
    cls, loss_key = LOSSES[name]
    z = torch.randn(2, 3, 4, generator=torch.Generator().manual_seed(0), requires_grad=True)
    loss_fn = with_latent(cls(FlatEncoder(3, 4)))
    loss_fn.set_keys(latent=("shared", "z"))
    td = _latent_td(z).rename_key_("latent", ("shared", "z"))
    loss_fn(td)[loss_key].backward()
    assert z.grad is not None and torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0
    assert all(p.grad is None for p in loss_fn.parameters())


# --------------------------------------------------------------------------- state dict, reduction


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_state_dict_round_trip(window, name):
    cls, loss_key = LOSSES[name]
    source, dest = cls(_pixel_encoder(0)), cls(_pixel_encoder(1))
    assert not torch.allclose(source(window)[loss_key], dest(window)[loss_key])
    state = source.state_dict()
    assert state and all(k.startswith("encoder_params.") for k in state)
    dest.load_state_dict(state)
    torch.testing.assert_close(dest(window)[loss_key], source(window)[loss_key])


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_reduction(name):
    cls, loss_key = LOSSES[name]
    td = _latent_td(torch.randn(3, 5, 4, generator=torch.Generator().manual_seed(1)))
    per_sample = with_latent(cls(FlatEncoder(3, 4), reduction="none"))(td)[loss_key]
    assert per_sample.shape == (3, 4)
    mean = with_latent(cls(FlatEncoder(3, 4)))(td)[loss_key]
    total = with_latent(cls(FlatEncoder(3, 4), reduction="sum"))(td)[loss_key]
    torch.testing.assert_close(mean, per_sample.mean())
    torch.testing.assert_close(total, per_sample.sum())
    with pytest.raises(ValueError, match="reduction must be one of"):
        with_latent(cls(FlatEncoder(3, 4), reduction="max"))


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_float32_under_autocast(name):
    cls, loss_key = LOSSES[name]
    td = _latent_td(torch.randn(2, 3, 4).to(torch.bfloat16))
    loss_fn = with_latent(cls(FlatEncoder(3, 4)))
    with torch.autocast("cpu", dtype=torch.bfloat16):
        out = loss_fn(td)
    assert all(out[k].dtype == torch.float32 for k in loss_fn.out_keys)


# --------------------------------------------------------------------------- ContrastiveLoss values


@pytest.mark.parametrize("exclude_predecessor", [True, False])
@pytest.mark.parametrize(
    "similarity, temperature", [("neg_sq_dist", 1.0), ("neg_sq_dist", 0.3), ("cosine", 0.1)]
)
def test_contrastive_matches_hand_computation(similarity, temperature, exclude_predecessor):
    z = torch.randn(2, 4, 2, generator=torch.Generator().manual_seed(2), dtype=torch.float64)
    td = _latent_td(z.float())
    out = with_latent(
        ContrastiveLoss(
            FlatEncoder(3, 2),
            similarity=similarity,
            temperature=temperature,
            exclude_predecessor=exclude_predecessor,
            reduction="none",
        )
    )(td)
    ref = _infonce_by_hand(
        z, td["episode"], td["step"], similarity, temperature, exclude_predecessor
    )
    torch.testing.assert_close(
        out["loss_contrastive"], torch.tensor(ref["losses"]), rtol=1e-5, atol=1e-5
    )
    for key in ("positive_distance", "negative_distance", "accuracy"):
        torch.testing.assert_close(out[key], torch.tensor(ref[key]), rtol=1e-5, atol=1e-5)


def test_contrastive_large_latents_are_precise():
    z = torch.randn(2, 4, 3, generator=torch.Generator().manual_seed(3), dtype=torch.float64)
    z = z + 1000.0  # far from 0: the centring keeps |a|^2 + |b|^2 - 2ab exact enough
    out = with_latent(ContrastiveLoss(FlatEncoder(3, 3), reduction="none"))(_latent_td(z.float()))
    td = _latent_td(z)
    ref = _infonce_by_hand(z, td["episode"], td["step"])
    torch.testing.assert_close(
        out["loss_contrastive"], torch.tensor(ref["losses"]).float(), rtol=1e-3, atol=1e-3
    )


def test_contrastive_excludes_identical_states_by_index():
    # Two overlapping windows of episode 7 (steps 0-2 and 1-3) plus one window of episode 8.
    episode = torch.tensor([[7, 7, 7], [7, 7, 7], [8, 8, 8]])
    step = torch.tensor([[0, 1, 2], [1, 2, 3], [0, 1, 2]])
    # Latents that do not reveal which frames are the same state.
    z = torch.randn(3, 3, 2, generator=torch.Generator().manual_seed(4), dtype=torch.float64)
    loss_fn = with_latent(ContrastiveLoss(FlatEncoder(3, 2), reduction="none"))
    out = loss_fn(_latent_td(z.float(), episode, step))
    ref = _infonce_by_hand(z, episode, step)
    torch.testing.assert_close(
        out["loss_contrastive"], torch.tensor(ref["losses"]).float(), rtol=1e-5, atol=1e-5
    )
    # Without the overlap (distinct episodes) the same latents give a different loss.
    distinct = torch.tensor([[7, 7, 7], [9, 9, 9], [8, 8, 8]])
    naive = loss_fn(_latent_td(z.float(), distinct, step))["loss_contrastive"]
    assert not torch.allclose(naive, out["loss_contrastive"])
    torch.testing.assert_close(
        naive, torch.tensor(_infonce_by_hand(z, distinct, step)["losses"]).float()
    )


def test_contrastive_float_equality_does_not_exclude():
    # Window 1 copies window 0's latents but holds other states: its frames stay negatives.
    z = torch.tensor([[[0.0, 0.0], [1.0, 0.0]]] * 2)
    step = torch.arange(2).expand(2, 2)
    loss_fn = with_latent(ContrastiveLoss(FlatEncoder(3, 2), reduction="none"))
    out = loss_fn(_latent_td(z))
    ref = _infonce_by_hand(z, torch.tensor([[0, 0], [1, 1]]), step)
    torch.testing.assert_close(out["loss_contrastive"], torch.tensor(ref["losses"]))
    assert out["accuracy"] == 0.0  # the copy of the anchor beats the positive
    # The same frames given one (episode, step) index are the same states: nothing is left to
    # contrast, the loss is log(1) = 0 and every positive wins.
    same = loss_fn(_latent_td(z, torch.zeros(2, 2, dtype=torch.long), step))
    assert (same["loss_contrastive"] == 0).all() and same["accuracy"] == 1.0


def test_contrastive_without_negatives_is_zero_and_finite():
    z = torch.randn(1, 2, 3, requires_grad=True)
    out = with_latent(ContrastiveLoss(FlatEncoder(3, 3)))(_latent_td(z))
    assert out["loss_contrastive"] == 0.0 and out["accuracy"] == 1.0
    assert torch.isnan(out["negative_distance"])
    out["loss_contrastive"].backward()
    assert torch.isfinite(z.grad).all()


# --------------------------------------------------------------------------- RegressiveLoss values


@pytest.mark.parametrize("target_distance", [1.0, 2.5])
def test_regressive_matches_hand_computation(target_distance):
    z = torch.randn(2, 4, 3, generator=torch.Generator().manual_seed(6), dtype=torch.float64)
    out = with_latent(
        RegressiveLoss(FlatEncoder(3, 3), target_distance=target_distance, reduction="none")
    )(_latent_td(z.float()))
    losses, mean_dist = _regressive_by_hand(z, target_distance)
    torch.testing.assert_close(out["loss_regressive"], torch.tensor(losses).float())
    torch.testing.assert_close(out["one_step_distance"], torch.tensor(mean_dist).float())


def test_regressive_zero_step_is_nan_safe():
    z = torch.tensor([[[0.0, 0.0], [0.0, 0.0], [3.0, 4.0]]], requires_grad=True)
    out = with_latent(RegressiveLoss(FlatEncoder(3, 2), reduction="none"))(_latent_td(z))
    torch.testing.assert_close(out["loss_regressive"], torch.tensor([[1.0, 16.0]]))
    out["loss_regressive"].sum().backward()
    assert torch.isfinite(z.grad).all()
    # only the 5-long step pulls: d/dz2 (|z2 - z1| - 1)^2 = 2 * 4 * (z2 - z1) / 5
    torch.testing.assert_close(z.grad[0, 2], torch.tensor([2 * 4 * 3 / 5, 2 * 4 * 4 / 5]))


def test_safe_norm():
    x = torch.tensor([[0.0, 0.0], [3.0, 4.0], [1e-20, 0.0]], requires_grad=True)
    n = safe_norm(x)
    torch.testing.assert_close(n, torch.linalg.vector_norm(x.detach(), dim=-1))
    n.sum().backward()
    assert torch.isfinite(x.grad).all() and (x.grad[0] == 0).all()


# --------------------------------------------------------------------------- bad input


@pytest.mark.parametrize("name", sorted(LOSSES))
def test_bad_windows(window, name):
    cls, _ = LOSSES[name]
    loss_fn = with_latent(cls(_pixel_encoder()))
    with pytest.raises(ValueError, match="at least 2 frames"):
        loss_fn(window[:, :1])
    with pytest.raises(ValueError, match=r"expected a \[B, T\+1\] window"):
        loss_fn(window[0])
    nan_pixels = window.clone().set("pixels", window["pixels"].float())
    nan_pixels["pixels"][1, 3, 0, 5, 5] = math.nan
    with pytest.raises(ValueError, match="NaN"):
        loss_fn(nan_pixels)
    with pytest.raises(KeyError, match="no 'pixels' entry and no 'latent'"):
        loss_fn(window.exclude("pixels"))
    with pytest.raises(ValueError, match="latents"):
        loss_fn(_latent_td(torch.randn(2, 3, 4)).set("latent", torch.randn(2, 3, 4, 1)))


@pytest.mark.parametrize("temperature", [0.0, -1.0, math.nan, math.inf])
def test_contrastive_bad_temperature(temperature):
    with pytest.raises(ValueError, match="temperature must be a finite number > 0"):
        with_latent(ContrastiveLoss(FlatEncoder(3, 2), temperature=temperature))


def test_contrastive_bad_arguments():
    with pytest.raises(ValueError, match="similarity must be one of"):
        with_latent(ContrastiveLoss(FlatEncoder(3, 2), similarity="dot"))
    loss_fn = with_latent(ContrastiveLoss(FlatEncoder(3, 2)))
    td = _latent_td(torch.randn(2, 3, 2))
    with pytest.raises(KeyError, match="episode"):
        loss_fn(td.exclude("episode"))
    with pytest.raises(ValueError, match="one trajectory"):
        loss_fn(td.set("episode", torch.tensor([[0, 0, 1], [2, 2, 2]])))


@pytest.mark.parametrize("target_distance", [0.0, -1.0, math.nan])
def test_regressive_bad_target_distance(target_distance):
    with pytest.raises(ValueError, match="target_distance must be a finite number > 0"):
        with_latent(RegressiveLoss(FlatEncoder(3, 2), target_distance=target_distance))


# --------------------------------------------------------------------------- learning


def _chain_windows(num_states: int, batch: int, frames: int, generator: torch.Generator):
    """Windows of a 1-D chain s_0 - s_1 - ... of one-hot states."""
    start = torch.randint(0, num_states - frames + 1, (batch, 1), generator=generator)
    step = start + torch.arange(frames)
    return TensorDict(
        pixels=nn.functional.one_hot(step, num_states).float(),
        episode=torch.zeros_like(step),
        step=step,
        batch_size=[batch, frames],
    )


@pytest.mark.slow
@pytest.mark.parametrize(
    "name, kwargs",
    [("regressive", {}), ("contrastive", {}), ("contrastive", {"exclude_predecessor": False})],
)
def test_learns_on_a_chain(name, kwargs, one_thread):
    cls, loss_key = LOSSES[name]
    K = 10
    torch.manual_seed(0)
    encoder = FlatEncoder(K, 4)
    loss_fn = cls(encoder, **kwargs)
    optim = torch.optim.Adam(loss_fn.parameters(), lr=0.05)
    g = torch.Generator().manual_seed(0)
    for _ in range(300):
        loss = loss_fn(_chain_windows(K, 16, 4, g))[loss_key]
        optim.zero_grad()
        loss.backward()
        optim.step()
    with torch.no_grad():
        z = encoder(torch.eye(K))
    one_step = (z[1:] - z[:-1]).norm(dim=-1)
    if cls is RegressiveLoss:
        assert (one_step - 1).abs().max() < 0.05, one_step
    else:
        # successive states closer than the other pairs
        pairs = torch.cdist(z, z)[torch.triu_indices(K, K, offset=2).unbind()]
        assert one_step.mean() < 0.7 * pairs.mean(), (one_step, pairs.mean())
        # with the predecessor among the negatives the one-step distances are far from uniform
        spread = one_step.max() / one_step.min()
        assert spread < 2.5 if loss_fn.exclude_predecessor else spread > 4.0, one_step
