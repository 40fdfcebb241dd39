"""Tests for torchrl_jepa.objectives.value_distance.ValueDistanceLoss (L_VF, paper eq. 1).

Layout follows TorchRL's ``test/objectives/test_iql.py``: input steadiness, gradient isolation,
target updates, keys, state dict, reductions, a hand computation, then learning checks on small
graphs with known shortest-path distances (``@pytest.mark.slow``).
"""

from __future__ import annotations

import doctest
import warnings
from collections import deque

import pytest
import torch
from scipy.stats import spearmanr
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SoftUpdate

from torchrl_jepa.models.distances import IQE, EuclideanDistance
from torchrl_jepa.models.encoders import StateEncoder
from torchrl_jepa.objectives import value_distance
from torchrl_jepa.objectives.value_distance import ValueDistanceLoss

OUT_KEYS = (
    "loss_value",
    "value_mean",
    "value_min",
    "value_max",
    "positive_residual_fraction",
    "one_step_distance",
)


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


class FlatEncoder(nn.Module):
    """``Linear`` on float "pixels" ``[..., F]``: the same call signature as StateEncoder."""

    def __init__(self, in_dim: int, latent_dim: int) -> None:
        super().__init__()
        self.lin = nn.Linear(in_dim, latent_dim)
        self.latent_dim = latent_dim

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.lin(pixels.float())


def _flat_window(batch: int = 3, frames: int = 5, dim: int = 4, seed: int = 0) -> TensorDict:
    g = _gen(seed)
    return TensorDict(
        {
            "pixels": torch.randn(batch, frames, dim, generator=g),
            "episode": torch.arange(batch)[:, None].expand(batch, frames).clone(),
            "step": torch.arange(frames).expand(batch, frames).clone(),
        },
        batch_size=[batch, frames],
    )


def _flat_loss(
    seed: int = 0, dim: int = 4, latent: int = 8, updater: bool = True, **kwargs
) -> ValueDistanceLoss:
    """Euclidean loss on a FlatEncoder with an EMA target encoder (not the default), and a
    SoftUpdate attached unless ``updater=False``."""
    torch.manual_seed(seed)
    kwargs.setdefault("target_encoder", True)
    kwargs.setdefault("num_random_goals", 4)
    kwargs.setdefault("generator", _gen(123))
    loss = ValueDistanceLoss(FlatEncoder(dim, latent), EuclideanDistance(), **kwargs)
    if updater:
        SoftUpdate(loss, tau=0.01)
    return loss


def _assert_td_equal(a: TensorDict, b: TensorDict) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        assert torch.equal(a.get(key), b.get(key)), key


def _total_abs_gap(a: TensorDict, b: TensorDict) -> float:
    return sum(float((a.get(k) - b.get(k)).abs().sum()) for k in a.keys(True, True))


# ----------------------------------------------------------------------------- construction


def test_defaults_keys_and_factories() -> None:
    loss = ValueDistanceLoss(FlatEncoder(4, 8), EuclideanDistance())
    assert (loss.gamma, loss.expectile) == (0.98, 0.8)
    assert loss.num_random_goals == 16 and loss.use_last_state_goal and loss.num_goals == 17
    assert loss.reduction == "mean"
    keys = loss.tensor_keys
    assert (keys.pixels, keys.proprio, keys.latent, keys.episode, keys.step, keys.goal) == (
        "pixels",
        "velocity",
        None,  # precomputed latents and own goals are opt-in (set_keys)
        "episode",
        "step",
        None,
    )
    assert tuple(loss.out_keys) == OUT_KEYS
    assert loss.in_keys == ["pixels", "episode", "step"]

    quasi = ValueDistanceLoss.quasi(FlatEncoder(4, 512))
    assert (quasi.gamma, quasi.expectile) == (0.93, 0.6)
    assert isinstance(quasi.distance, IQE)
    assert (quasi.distance.num_components, quasi.distance.dim_per_component) == (64, 8)
    assert quasi.distance.reduction == "maxmean"
    small = ValueDistanceLoss.quasi(nn.Linear(4, 16), 16, num_components=2, num_random_goals=3)
    assert (small.distance.num_components, small.distance.dim_per_component) == (2, 8)
    assert small.num_random_goals == 3
    with pytest.raises(ValueError, match="latent_dim is required"):
        ValueDistanceLoss.quasi(nn.Linear(4, 16))
    assert isinstance(ValueDistanceLoss.euclidean(nn.Linear(4, 8)).distance, EuclideanDistance)

    enc = StateEncoder.small(proprio_dim=2)
    assert ValueDistanceLoss(enc, EuclideanDistance()).in_keys == [
        "pixels",
        "velocity",
        "episode",
        "step",
    ]


def test_docstring_example_runs() -> None:
    finder = doctest.DocTestFinder()
    runner = doctest.DocTestRunner(optionflags=doctest.ELLIPSIS)
    (test,) = [t for t in finder.find(value_distance) if t.name.endswith("ValueDistanceLoss")]
    assert test.examples
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # the example attaches an updater
        runner.run(test)
    assert runner.failures == 0


def test_value_is_negated_distance_in_state_goal_order() -> None:
    loss = ValueDistanceLoss.quasi(nn.Linear(4, 16), 16, num_components=2)
    x = torch.tensor([[0.0] * 16])
    y = torch.tensor([[1.0] * 16])
    # IQE: d(x, y) > 0 where y >= x coordinate-wise, d(y, x) = 0.
    assert loss.value(x, y).item() == pytest.approx(-loss.distance(x, y).item())
    assert loss.value(x, y).item() < 0
    assert loss.value(y, x).item() == 0
    assert loss.value(x.bfloat16(), y.bfloat16()).dtype == torch.float32


# ----------------------------------------------------------------------------- TorchRL conventions


@pytest.mark.parametrize("kind", ["euclidean", "iqe"])
def test_real_window_steady_outputs_and_gradients(window, kind: str) -> None:
    torch.manual_seed(0)
    enc = StateEncoder.small()
    if kind == "iqe":
        loss = ValueDistanceLoss.quasi(
            enc, num_random_goals=8, generator=_gen(0), target_encoder=True
        )
    else:
        loss = ValueDistanceLoss(
            enc, EuclideanDistance(), num_random_goals=8, generator=_gen(0), target_encoder=True
        )
    SoftUpdate(loss, tau=0.01)
    before = window.clone()
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # an updater is attached: no warning
        out = loss(window)
    _assert_td_equal(window, before)  # the input td is not modified

    assert set(out.keys()) == set(OUT_KEYS)
    assert out.batch_size == torch.Size([])
    for key in OUT_KEYS:
        assert out[key].shape == torch.Size([]) and torch.isfinite(out[key]), key
        assert out[key].dtype == torch.float32
        assert out[key].requires_grad == (key == "loss_value"), key
    assert out["value_max"] <= 0 and out["value_min"] <= out["value_mean"] <= out["value_max"]
    assert 0 <= out["positive_residual_fraction"] <= 1
    assert out["one_step_distance"] >= 0

    out["loss_value"].backward()
    # Gradient isolation: every trainable online param gets a gradient, target params none.
    for name, p in loss.encoder_params.items(True, True):
        if p.requires_grad:
            assert p.grad is not None and torch.isfinite(p.grad).all(), name
    assert any(
        p.grad.abs().sum() > 0 for p in loss.encoder_params.values(True, True) if p.requires_grad
    )
    for name, p in loss.target_encoder_params.items(True, True):
        assert not p.requires_grad and p.grad is None, name
    if kind == "iqe":
        assert loss.distance.raw_alpha.grad is not None
        assert loss.distance.raw_alpha.grad.abs() > 0
    # named_parameters hides targets and lists each parameter once.
    names = [n for n, _ in loss.named_parameters()]
    assert names and not any("target" in n for n in names)
    assert len(set(map(id, loss.parameters()))) == len(names)
    n_expected = sum(1 for p in enc.parameters()) + sum(1 for _ in loss.distance.parameters())
    assert len(names) == n_expected


def test_warns_without_target_updater() -> None:
    loss = _flat_loss(updater=False)
    with pytest.warns(UserWarning, match="No target network updater"):
        loss(_flat_window())


def test_soft_update_moves_target_towards_online() -> None:
    loss = _flat_loss(updater=False)
    tau = 0.1
    updater = SoftUpdate(loss, tau=tau)
    optim = torch.optim.SGD(loss.parameters(), lr=0.5)
    online, target = loss.encoder_params, loss.target_encoder_params
    assert (online.data == target).all()
    loss(_flat_window())["loss_value"].backward()
    optim.step()
    old_target = target.clone()
    gap = _total_abs_gap(online.data, old_target)
    assert gap > 0
    updater.step()
    for key in online.keys(True, True):
        expected = old_target.get(key) + tau * (online.get(key).data - old_target.get(key))
        torch.testing.assert_close(target.get(key), expected)
    assert _total_abs_gap(online.data, target) < gap
    for p in target.values(True, True):
        assert p.grad is None


def test_stop_gradient_target_equals_a_hard_copy_every_step() -> None:
    """target_encoder=False trains exactly like a target encoder copied after every step
    (BatchNorm in train mode included), without target parameters or an updater."""
    from torchrl.objectives import HardUpdate

    g = _gen(5)
    window = TensorDict(
        {
            "pixels": torch.randint(0, 256, (3, 4, 2, 64, 64), dtype=torch.uint8, generator=g),
            "episode": torch.arange(3)[:, None].expand(3, 4).clone(),
            "step": torch.arange(4).expand(3, 4).clone(),
        },
        batch_size=[3, 4],
    )
    runs = []
    for target_encoder in (True, False):
        torch.manual_seed(0)
        loss = ValueDistanceLoss(
            StateEncoder.small(),
            EuclideanDistance(),
            num_random_goals=3,
            generator=_gen(1),
            target_encoder=target_encoder,
        )
        assert loss.has_target == target_encoder
        assert ("target_encoder_params" in dict(loss.named_children())) == target_encoder
        updater = HardUpdate(loss, value_network_update_interval=1) if target_encoder else None
        optim = torch.optim.Adam(loss.parameters(), lr=1e-3)
        values = []
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # no "No target network updater" warning
            for _ in range(3):
                out = loss(window)
                values.append(out["loss_value"].detach())
                optim.zero_grad()
                out["loss_value"].backward()
                optim.step()
                if updater is not None:
                    updater.step()
        runs.append((torch.stack(values), loss.encoder_params.clone().detach()))
    (values_a, params_a), (values_b, params_b) = runs
    assert values_a[0] > 0 and not torch.equal(values_a[0], values_a[-1])  # it trains
    torch.testing.assert_close(values_a, values_b, rtol=1e-5, atol=1e-6)
    for key in params_a.keys(True, True):
        torch.testing.assert_close(params_a.get(key), params_b.get(key), rtol=1e-4, atol=1e-6)
    # without a target encoder the latents alone suffice
    loss.set_keys(latent="latent")
    latent_only = TensorDict(
        {"latent": torch.randn(3, 4, 512), "episode": window["episode"], "step": window["step"]},
        batch_size=[3, 4],
    )
    assert torch.isfinite(loss(latent_only)["loss_value"])


def test_set_keys_remaps_and_rejects_unknown() -> None:
    td = _flat_window()
    ref = _flat_loss()(td)["loss_value"]

    loss = _flat_loss()
    loss.set_keys(pixels="obs", episode=("meta", "ep"), step="t")
    assert loss.in_keys == ["obs", ("meta", "ep"), "t"]
    renamed = TensorDict(
        {"obs": td["pixels"], "meta": {"ep": td["episode"]}, "t": td["step"]}, batch_size=td.shape
    )
    torch.testing.assert_close(loss(renamed)["loss_value"], ref)
    with pytest.raises(KeyError, match="'obs'"):
        loss(td)  # the default key is no longer read

    with pytest.raises(ValueError, match="not an accepted tensordict key"):
        loss.set_keys(action="action")
    loss.set_keys(pixels=None)  # None restores the default
    assert loss.tensor_keys.pixels == "pixels"


def test_latent_key_replaces_online_encoding() -> None:
    td = _flat_window()
    loss = _flat_loss()
    ref = loss(td)
    with loss.encoder_params.to_module(loss.encoder):
        latent = loss.encoder(td["pixels"])
    td_lat = td.clone().set("latent", latent)
    loss.set_keys(latent="latent")
    loss.generator = _gen(123)
    out = loss(td_lat)
    for key in OUT_KEYS:
        torch.testing.assert_close(out[key], ref[key])
    # A caller-supplied latent in bf16 is computed in float32.
    loss.generator = _gen(123)
    out_bf16 = loss(td.clone().set("latent", latent.bfloat16()))
    assert out_bf16["loss_value"].dtype == torch.float32
    torch.testing.assert_close(out_bf16["loss_value"], ref["loss_value"], rtol=0.05, atol=1e-3)


def test_generator_reproducible() -> None:
    td = _flat_window()
    a = _flat_loss(generator=_gen(5))(td)["loss_value"]
    b = _flat_loss(generator=_gen(5))(td)["loss_value"]
    c = _flat_loss(generator=_gen(6))(td)["loss_value"]
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_state_dict_round_trip() -> None:
    td = _flat_window()
    src = ValueDistanceLoss.quasi(
        FlatEncoder(4, 16), num_components=2, generator=_gen(1), target_encoder=True
    )
    updater = SoftUpdate(src, tau=0.3)
    optim = torch.optim.Adam(src.parameters(), lr=0.1)
    src(td)["loss_value"].backward()
    optim.step()
    updater.step()  # target now differs from both its init and the online params
    assert not (src.encoder_params.data == src.target_encoder_params).all()

    torch.manual_seed(99)
    dst = ValueDistanceLoss.quasi(
        FlatEncoder(4, 16), num_components=2, alpha_init=0.5, target_encoder=True
    )
    SoftUpdate(dst, tau=0.3)
    assert set(dst.state_dict()) == set(src.state_dict())
    dst.load_state_dict(src.state_dict())
    assert (dst.target_encoder_params == src.target_encoder_params).all()
    assert (dst.encoder_params.data == src.encoder_params.data).all()
    assert torch.equal(dst.distance.raw_alpha, src.distance.raw_alpha)
    src.generator, dst.generator = _gen(7), _gen(7)
    a, b = src(td), dst(td)
    for key in OUT_KEYS:
        assert torch.equal(a[key], b[key]), key


def test_reductions_consistent() -> None:
    td = _flat_window(batch=3, frames=5)
    outs = {}
    for reduction in ("none", "sum", "mean", None):
        loss = _flat_loss(num_random_goals=4, reduction=reduction)
        outs[reduction] = loss(td)
    per_term = outs["none"]["loss_value"]
    assert per_term.shape == torch.Size([3, 4, 5])  # [B, T, N], N = 1 + 4
    assert (per_term >= 0).all()
    torch.testing.assert_close(outs["sum"]["loss_value"], per_term.sum())
    torch.testing.assert_close(outs["mean"]["loss_value"], per_term.mean())
    torch.testing.assert_close(outs[None]["loss_value"], per_term.mean())
    torch.testing.assert_close(outs["sum"]["loss_value"], outs["mean"]["loss_value"] * 3 * 4 * 5)
    for key in OUT_KEYS[1:]:  # diagnostics do not depend on the reduction
        assert outs["none"][key].shape == torch.Size([])
        torch.testing.assert_close(outs["none"][key], outs["mean"][key])
    with pytest.raises(ValueError, match="reduction must be one of"):
        _flat_loss(reduction="max")


# ----------------------------------------------------------------------------- the formula


@pytest.mark.parametrize(
    ("use_last", "num_random"), [(True, 0), (True, 6), (False, 6)], ids=["last", "both", "random"]
)
def test_loss_matches_hand_computation(use_last: bool, num_random: int) -> None:
    """Per-term loss against explicit Python loops over (b, t, n).

    Two windows of episode 0 overlap (steps 0..2 and 1..3), so some random goals equal some
    states by index; states are a table by step, so equal indices also mean equal pixels.
    """
    gamma, tau, seed = 0.9, 0.7, 3
    pix_of_step = [[0.5, -1.0], [1.5, 0.25], [-0.75, 2.0], [0.1, 0.9]]
    episode = [[0, 0, 0], [0, 0, 0]]
    step = [[0, 1, 2], [1, 2, 3]]
    batch, frames = 2, 3
    td = TensorDict(
        {
            "pixels": torch.tensor([[pix_of_step[s] for s in row] for row in step]),
            "episode": torch.tensor(episode),
            "step": torch.tensor(step),
        },
        batch_size=[batch, frames],
    )
    encoder = nn.Linear(2, 2)
    w_on, b_on = [[1.0, 0.5], [-0.5, 2.0]], [0.1, -0.2]
    w_tg, b_tg = [[0.8, 0.0], [0.3, 1.5]], [0.0, 0.4]
    loss = ValueDistanceLoss(
        encoder,
        EuclideanDistance(),
        gamma=gamma,
        expectile=tau,
        num_random_goals=num_random,
        use_last_state_goal=use_last,
        reduction="none",
        generator=_gen(seed),
        target_encoder=True,
    )
    SoftUpdate(loss, tau=0.01)
    with torch.no_grad():
        loss.encoder_params["weight"].copy_(torch.tensor(w_on))
        loss.encoder_params["bias"].copy_(torch.tensor(b_on))
        loss.target_encoder_params["weight"].copy_(torch.tensor(w_tg))
        loss.target_encoder_params["bias"].copy_(torch.tensor(b_tg))
    out = loss(td)

    # Hand computation in float64 with explicit loops; the online weights carry autograd so the
    # gradient (through states *and* goals of V_θ, not through V_θ̄) can be checked too.
    w_on_t = torch.tensor(w_on, dtype=torch.float64, requires_grad=True)
    b_on_t = torch.tensor(b_on, dtype=torch.float64, requires_grad=True)
    w_tg_t, b_tg_t = (
        torch.tensor(w_tg, dtype=torch.float64),
        torch.tensor(b_tg, dtype=torch.float64),
    )

    def enc(w, b, p):
        return torch.stack([sum(w[i, j] * p[j] for j in range(2)) + b[i] for i in range(2)])

    def dist(u, v):
        sq = sum((u[i] - v[i]) ** 2 for i in range(2))
        return sq.sqrt() if sq > 0 else sq * 0.0

    # Documented goal protocol: flat row-major (b, t) indices from one randint call.
    flat = torch.randint(batch * frames, (num_random,), generator=_gen(seed)).tolist()
    expected, values, residuals, equal_terms = [], [], [], 0
    for b in range(batch):
        goals = ([(b, frames - 1)] if use_last else []) + [divmod(i, frames) for i in flat]
        rows = []
        for t in range(frames - 1):
            cells = []
            for gb, gt in goals:
                s = pix_of_step[step[b][t]]
                s_next = pix_of_step[step[b][t + 1]]
                g = pix_of_step[step[gb][gt]]
                same = episode[b][t] == episode[gb][gt] and step[b][t] == step[gb][gt]
                equal_terms += same
                v = -dist(enc(w_on_t, b_on_t, s), enc(w_on_t, b_on_t, g))
                v_next = -dist(enc(w_tg_t, b_tg_t, s_next), enc(w_tg_t, b_tg_t, g))
                x = -(0.0 if same else 1.0) + gamma * v_next - v
                weight = abs(tau - (1.0 if x.item() < 0 else 0.0))
                cells.append(weight * x * x)
                values.append(v.item())
                residuals.append(x.item())
            rows.append(torch.stack(cells))
        expected.append(torch.stack(rows))
    expected = torch.stack(expected)
    assert any(x > 0 for x in residuals) and any(x < 0 for x in residuals)
    if num_random:
        assert equal_terms > 0, "test design: some goal should equal a state by index"
    n_goals = int(use_last) + num_random
    assert out["loss_value"].shape == torch.Size([batch, frames - 1, n_goals])
    torch.testing.assert_close(out["loss_value"].double(), expected.detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["value_mean"], torch.tensor(sum(values) / len(values)))
    torch.testing.assert_close(out["value_min"], torch.tensor(min(values)))
    torch.testing.assert_close(out["value_max"], torch.tensor(max(values)))
    frac = sum(x > 0 for x in residuals) / len(residuals)
    torch.testing.assert_close(out["positive_residual_fraction"], torch.tensor(frac))
    one_step = [
        dist(
            enc(w_on_t, b_on_t, pix_of_step[step[b][t]]),
            enc(w_on_t, b_on_t, pix_of_step[step[b][t + 1]]),
        ).item()
        for b in range(batch)
        for t in range(frames - 1)
    ]
    torch.testing.assert_close(
        out["one_step_distance"], torch.tensor(sum(one_step) / len(one_step))
    )

    out["loss_value"].mean().backward()
    expected.mean().backward()
    torch.testing.assert_close(
        loss.encoder_params["weight"].grad.double(), w_on_t.grad, rtol=1e-4, atol=1e-6
    )
    torch.testing.assert_close(
        loss.encoder_params["bias"].grad.double(), b_on_t.grad, rtol=1e-4, atol=1e-6
    )
    assert loss.target_encoder_params["weight"].grad is None


def test_indicator_uses_episode_and_step_not_pixels() -> None:
    """Identical pixels everywhere: V = V̄ = 0, so each term is (1 - τ)·1[s_t ≠ g] exactly."""
    tau = 0.8
    pixels = torch.ones(1, 3, 4)
    loss = _flat_loss(num_random_goals=0, expectile=tau, reduction="none")
    td = TensorDict(
        {
            "pixels": pixels,
            "episode": torch.zeros(1, 3, dtype=torch.long),
            "step": torch.tensor([[4, 5, 6]]),
        },
        batch_size=[1, 3],
    )
    out = loss(td)
    # different steps -> different states although the pixels are equal: x = -1
    torch.testing.assert_close(out["loss_value"], torch.full((1, 2, 1), 1 - tau))
    assert out["positive_residual_fraction"] == 0

    # the goal (last frame) shares the index of s_0: indicator 0 there
    td_same = td.clone()
    td_same["step"] = torch.tensor([[4, 5, 4]])
    out = loss(td_same)
    torch.testing.assert_close(out["loss_value"], torch.tensor([[[0.0], [1 - tau]]]))

    # same step, other episode -> different state
    td_ep = td_same.clone()
    td_ep["episode"] = torch.tensor([[0, 0, 1]])
    torch.testing.assert_close(loss(td_ep)["loss_value"], torch.full((1, 2, 1), 1 - tau))


def test_random_goals_equal_by_index() -> None:
    """B=1, two identical frames: a random goal hitting s_0 gives 0, one hitting s_1 gives 1-τ."""
    tau = 0.6
    loss = _flat_loss(
        num_random_goals=64, use_last_state_goal=False, expectile=tau, reduction="none"
    )
    td = TensorDict(
        {
            "pixels": torch.zeros(1, 2, 4),
            "episode": torch.tensor([[3, 3]]),
            "step": torch.tensor([[0, 1]]),
        },
        batch_size=[1, 2],
    )
    terms = loss(td)["loss_value"].flatten()
    zero = terms == 0
    assert zero.any() and (~zero).any()
    torch.testing.assert_close(terms[~zero], torch.full_like(terms[~zero], 1 - tau))


# ----------------------------------------------------------------------------- bad input


def test_bad_inputs() -> None:
    for name in ("gamma", "expectile"):
        for bad in (0.0, 1.0, 1.5, -0.1):
            with pytest.raises(ValueError, match=f"{name} must lie in"):
                _flat_loss(**{name: bad})
    with pytest.raises(ValueError, match="no goals"):
        _flat_loss(num_random_goals=0, use_last_state_goal=False)
    with pytest.raises(ValueError, match="num_random_goals must be >= 0"):
        _flat_loss(num_random_goals=-1)
    with pytest.raises(TypeError, match="num_random_goals must be an int"):
        _flat_loss(num_random_goals=2.5)

    loss = _flat_loss()
    with pytest.raises(ValueError, match="at least 2 frames"):
        loss(_flat_window(frames=1))
    with pytest.raises(ValueError, match=r"\[B, T\+1\] window"):
        loss(_flat_window()[0])
    td = _flat_window()
    td["pixels"][1, 2, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        loss(td)
    with pytest.raises(KeyError, match="'episode'"):
        loss(_flat_window().exclude("episode"))
    with pytest.raises(KeyError, match="'step'"):
        loss(_flat_window().exclude("step"))
    td = _flat_window()
    td["step"] = td["step"].float()
    with pytest.raises(TypeError, match="integer"):
        loss(td)
    td = _flat_window()
    loss.set_keys(latent="latent")
    with pytest.raises(KeyError, match="'pixels' for the target latents"):
        loss(
            TensorDict(
                {"latent": torch.zeros(3, 5, 8), "episode": td["episode"], "step": td["step"]},
                [3, 5],
            )
        )


# ----------------------------------------------------------------------------- learning


def _grid_graph(size: int = 7, wall_col: int = 3, gap_row: int = 3) -> torch.Tensor:
    """Neighbour table [n, 5] (stay, down, up, right, left) of a grid with a one-gap wall."""
    free = [(r, c) for r in range(size) for c in range(size) if c != wall_col or r == gap_row]
    index = {p: i for i, p in enumerate(free)}
    table = []
    for r, c in free:
        moves = [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)]
        table.append([index.get((r + dr, c + dc), index[(r, c)]) for dr, dc in moves])
    return torch.tensor(table)


def _cycle_graph(n: int = 12) -> torch.Tensor:
    """One-way cycle: from i, stay or move to i+1 (mod n)."""
    return torch.tensor([[i, (i + 1) % n] for i in range(n)])


def _shortest_paths(table: torch.Tensor) -> torch.Tensor:
    """BFS from every node: d[s, g] = number of moves from s to g."""
    n = table.shape[0]
    d = torch.full((n, n), -1)
    for src in range(n):
        d[src, src] = 0
        queue = deque([src])
        while queue:
            u = queue.popleft()
            for v in table[u].tolist():
                if d[src, v] < 0:
                    d[src, v] = d[src, u] + 1
                    queue.append(v)
    assert (d >= 0).all()
    return d


def _random_walks(
    table: torch.Tensor, batch: int, frames: int, gen, first_episode: int
) -> TensorDict:
    n, num_moves = table.shape
    s = torch.randint(n, (batch,), generator=gen)
    states = [s]
    for _ in range(frames - 1):
        s = table[s, torch.randint(num_moves, (batch,), generator=gen)]
        states.append(s)
    states = torch.stack(states, 1)
    return TensorDict(
        {
            "pixels": nn.functional.one_hot(states, n).float(),
            "episode": (first_episode + torch.arange(batch))[:, None].expand(batch, frames).clone(),
            "step": torch.arange(frames).expand(batch, frames).clone(),
        },
        batch_size=[batch, frames],
    )


def _fit_spearman(table, make_loss, *, steps, batch, lr, ema_tau, seed=0, frames=17) -> float:
    """Train on random walks; Spearman of learnt d(E(s), E(g)) vs the true d over all s != g."""
    torch.manual_seed(seed)
    loss = make_loss(_gen(seed))
    updater = SoftUpdate(loss, tau=ema_tau) if loss.has_target else None
    optim = torch.optim.Adam(loss.parameters(), lr=lr)
    data_gen = _gen(seed + 1)
    for it in range(steps):
        out = loss(_random_walks(table, batch, frames, data_gen, it * batch))
        optim.zero_grad()
        out["loss_value"].backward()
        optim.step()
        if updater is not None:
            updater.step()
    n = table.shape[0]
    with torch.no_grad(), loss.encoder_params.to_module(loss.encoder):
        z = loss.encoder(torch.eye(n))
        learnt = loss.distance(z[:, None], z[None, :])
    true = _shortest_paths(table)
    off_diag = ~torch.eye(n, dtype=torch.bool)
    return float(spearmanr(learnt[off_diag].numpy(), true[off_diag].numpy()).statistic)


@pytest.mark.slow
@pytest.mark.usefixtures("one_thread")
def test_learns_grid_shortest_paths_euclidean() -> None:
    table = _grid_graph()
    n = table.shape[0]
    rho = _fit_spearman(
        table,
        lambda g: ValueDistanceLoss(
            FlatEncoder(n, 16),
            EuclideanDistance(),
            num_random_goals=16,
            generator=g,
            target_encoder=True,
        ),  # paper's VF defaults gamma=0.98, expectile=0.8; a fast EMA target (tau 0.2)
        steps=500,
        batch=32,
        lr=2e-2,
        ema_tau=0.2,
    )
    print(f"grid 7x7 with a wall gap, Euclidean VF: Spearman = {rho:.3f}")
    assert rho >= 0.9


@pytest.mark.slow
@pytest.mark.usefixtures("one_thread")
def test_iqe_fits_directed_cycle_better_than_euclidean() -> None:
    """On a one-way cycle d(i, j) = (j - i) mod n is asymmetric; any symmetric d has Spearman 0."""
    table = _cycle_graph(12)
    n = table.shape[0]
    kwargs = dict(num_random_goals=8, gamma=0.93, expectile=0.6)  # the paper's VF_quasi values
    common = dict(steps=500, batch=16, lr=3e-2, ema_tau=0.2)
    rho_iqe = _fit_spearman(
        table,
        lambda g: ValueDistanceLoss.quasi(
            FlatEncoder(n, 64), generator=g, target_encoder=True, **kwargs
        ),
        **common,
    )
    rho_euc = _fit_spearman(
        table,
        lambda g: ValueDistanceLoss(
            FlatEncoder(n, 64), EuclideanDistance(), generator=g, target_encoder=True, **kwargs
        ),
        **common,
    )
    print(f"directed 12-cycle: Spearman IQE = {rho_iqe:.3f}, Euclidean = {rho_euc:.3f}")
    assert abs(rho_euc) < 0.1
    assert rho_iqe >= 0.9
    assert rho_iqe - rho_euc >= 0.5


def test_an_empty_batch_of_windows_is_refused_by_name():
    loss = _flat_loss()
    with pytest.raises(ValueError, match=r"ValueDistanceLoss needs at least one window.*\[0, 5\]"):
        loss(_flat_window(batch=0))
