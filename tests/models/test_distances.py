"""Tests for torchrl_jepa.models.distances (Euclidean, squared, IQE)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch.func import functional_call

from torchrl_jepa.models.distances import (
    IQE,
    EuclideanDistance,
    SquaredDistance,
    make_distance,
)

ALL_REDUCTIONS = ("maxmean", "sum", "mean", "max")


def _gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _union_length(x: np.ndarray, y: np.ndarray) -> float:
    """Brute force: merge the sorted non-empty intervals [x_j, y_j] and sum their lengths."""
    intervals = sorted((a, b) for a, b in zip(x, y, strict=True) if a < b)
    total, cur_start, cur_end = 0.0, None, None
    for a, b in intervals:
        if cur_end is None or a > cur_end:
            if cur_end is not None:
                total += cur_end - cur_start
            cur_start, cur_end = a, b
        else:
            cur_end = max(cur_end, b)
    if cur_end is not None:
        total += cur_end - cur_start
    return total


def _tie_free(batch: int, k_comp: int, k_dim: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    """float64 x, y [batch, K*k] whose 2k endpoints per component are >= 0.08 apart."""
    g = _gen(seed)
    ranks = torch.argsort(torch.rand(batch, k_comp, 2 * k_dim, generator=g), dim=-1)
    vals = ranks.double() * 0.1 + 0.02 * torch.rand(ranks.shape, generator=g, dtype=torch.float64)
    x = vals[..., :k_dim].reshape(batch, -1).clone().requires_grad_(True)
    y = vals[..., k_dim:].reshape(batch, -1).clone().requires_grad_(True)
    return x, y


# ----------------------------------------------------------------------------- IQE values


@pytest.mark.parametrize("with_grad", [True, False], ids=["autograd", "in_place"])
@pytest.mark.parametrize("k", [1, 2, 3, 5, 8, 12, 16])
def test_iqe_components_match_brute_force(k: int, with_grad: bool) -> None:
    """The ends-sorted kernel is exact, with autograd and in place without it."""
    n, num_comp = 60, 3
    g = _gen(k)
    x = torch.randn(n, num_comp * k, generator=g, dtype=torch.float64)
    y = torch.randn(n, num_comp * k, generator=g, dtype=torch.float64)
    # Some exact ties and some empty intervals.
    y[:5, :k] = x[:5, :k]
    x[5:10, 0] = y[5:10, 0]
    x[10:15, :] = x[10:15, :1]  # all starts tied
    with torch.set_grad_enabled(with_grad):
        comps = IQE(num_comp, k).components(x.requires_grad_(with_grad), y).detach()
    assert comps.shape == (n, num_comp)
    xs = x.detach().numpy().reshape(n, num_comp, k)
    ys = y.numpy().reshape(n, num_comp, k)
    expected = np.array(
        [[_union_length(xs[b, i], ys[b, i]) for i in range(num_comp)] for b in range(n)]
    )
    np.testing.assert_allclose(comps.numpy(), expected, rtol=1e-12, atol=1e-12)


def test_iqe_kernel_gradients_and_broadcast_goals_match_the_sweep_line() -> None:
    """Sorting the goals before broadcasting (one sort per goal) changes nothing: values and
    gradients equal the 2k-endpoint sweep line on the materialised pairs."""
    from torchrl_jepa.models.distances import _union_ends, _union_sweep

    x, y = _tie_free(24, 4, 8, seed=11)
    x = x.detach().reshape(6, 4, 1, 4, 8).requires_grad_()  # states [6, 4, 1]
    y = y.detach().reshape(6, 4, 4, 8)[:1, :3].unsqueeze(0).requires_grad_()  # goals [1, 1, 3]
    out = _union_ends(x, y)
    assert out.shape == (6, 4, 3, 4)
    xb, yb = torch.broadcast_tensors(x, y)
    ref = _union_sweep(xb, yb)
    torch.testing.assert_close(out, ref, rtol=1e-12, atol=1e-12)
    w = torch.randn(out.shape, generator=_gen(4), dtype=torch.float64)
    gx, gy = torch.autograd.grad((out * w).sum(), (x, y))
    rx, ry = torch.autograd.grad((ref * w).sum(), (x, y))
    torch.testing.assert_close(gx, rx, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gy, ry, rtol=1e-12, atol=1e-12)
    with torch.no_grad():
        torch.testing.assert_close(_union_ends(x, y), ref.detach(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("reduction", ALL_REDUCTIONS)
def test_iqe_zero_on_diagonal_and_nonnegative(reduction: str) -> None:
    g = _gen(1)
    iqe = IQE(16, 8, reduction=reduction)
    x = torch.randn(32, 128, generator=g)
    y = torch.randn(32, 128, generator=g)
    assert torch.equal(iqe(x, x), torch.zeros(32))
    d = iqe(x, y)
    assert (d >= 0).all() and (d > 0).any()


@pytest.mark.parametrize("reduction", ["maxmean", "sum"])
def test_iqe_triangle_inequality(reduction: str) -> None:
    g = _gen(2)
    iqe = IQE(64, 8, reduction=reduction)
    pts = torch.randn(40, 512, generator=g)
    d = iqe.pairwise(pts, pts)  # [a, b]
    slack = d[:, :, None] + d[None, :, :] - d[:, None, :]  # d(a,b) + d(b,c) - d(a,c)
    assert slack.min().item() >= -1e-4


def test_iqe_asymmetric() -> None:
    g = _gen(3)
    iqe = IQE(64, 8)
    x = torch.randn(40, 512, generator=g)
    y = torch.randn(40, 512, generator=g)
    dxy, dyx = iqe(x, y), iqe(y, x)
    assert (dxy - dyx).abs().max().item() > 0.1
    assert (dxy - dyx).abs().min().item() > 0  # every pair differs


def test_iqe_k1_sum_is_relu_sum() -> None:
    g = _gen(4)
    x = torch.randn(20, 32, generator=g)
    y = torch.randn(20, 32, generator=g)
    d = IQE(32, 1, reduction="sum")(x, y)
    torch.testing.assert_close(d, torch.relu(y - x).sum(-1))


@pytest.mark.parametrize("reduction", ALL_REDUCTIONS)
def test_iqe_zero_when_x_dominates_y(reduction: str) -> None:
    g = _gen(5)
    x = torch.randn(16, 64, generator=g)
    y = x - torch.rand(16, 64, generator=g)
    y[:, :3] = x[:, :3]  # equality counts as x >= y
    assert torch.equal(IQE(8, 8, reduction=reduction)(x, y), torch.zeros(16))


@pytest.mark.parametrize("reduction", ALL_REDUCTIONS)
def test_iqe_invariances(reduction: str) -> None:
    g = _gen(6)
    iqe = IQE(8, 8, reduction=reduction, alpha_init=0.3)
    x = torch.randn(16, 64, generator=g, dtype=torch.float64)
    y = torch.randn(16, 64, generator=g, dtype=torch.float64)
    d = iqe(x, y)
    # Positive homogeneity.
    torch.testing.assert_close(iqe(2.5 * x, 2.5 * y), 2.5 * d)
    # Per-component translation.
    shift = torch.randn(16, 8, 1, generator=g, dtype=torch.float64).expand(16, 8, 8).reshape(16, 64)
    torch.testing.assert_close(iqe(x + shift, y + shift), d)
    # Same permutation of coordinates within every component.
    perm = torch.cat([torch.randperm(8, generator=g) + 8 * i for i in range(8)])
    torch.testing.assert_close(iqe(x[:, perm], y[:, perm]), d)


def test_iqe_maxmean_convention() -> None:
    g = _gen(7)
    x = torch.randn(10, 64, generator=g)
    y = torch.randn(10, 64, generator=g)
    iqe = IQE(8, 8, reduction="maxmean", alpha_init=-1.0)
    a = torch.sigmoid(torch.tensor(-1.0))
    assert torch.isclose(iqe.alpha, a)
    mean = IQE(8, 8, reduction="mean")(x, y)
    mx = IQE(8, 8, reduction="max")(x, y)
    torch.testing.assert_close(iqe(x, y), (1 - a) * mean + a * mx)
    assert isinstance(iqe.raw_alpha, torch.nn.Parameter)
    assert IQE(8, 8, reduction="sum").raw_alpha is None
    assert list(IQE(8, 8, reduction="sum").parameters()) == []


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("reduction", ALL_REDUCTIONS)
def test_iqe_gradcheck(reduction: str) -> None:
    iqe = IQE(3, 4, reduction=reduction, alpha_init=0.4).double()
    x, y = _tie_free(batch=2, k_comp=3, k_dim=4, seed=8)
    assert torch.autograd.gradcheck(iqe, (x, y))
    if reduction == "maxmean":
        raw = iqe.raw_alpha.detach().clone().requires_grad_(True)

        def fn(x_, y_, raw_):
            return functional_call(iqe, {"raw_alpha": raw_}, (x_, y_))

        assert torch.autograd.gradcheck(fn, (x, y, raw))
        # raw_alpha receives a non-zero gradient through the module too.
        iqe(x, y).sum().backward()
        assert iqe.raw_alpha.grad is not None and iqe.raw_alpha.grad.abs() > 0


def test_iqe_gradient_at_diagonal_is_finite() -> None:
    x = torch.randn(4, 64, generator=_gen(9), requires_grad=True)
    IQE(8, 8)(x, x.detach().clone()).sum().backward()
    assert torch.isfinite(x.grad).all()


def test_euclidean_matches_norm_and_gradcheck() -> None:
    g = _gen(10)
    x = torch.randn(5, 7, 16, generator=g, dtype=torch.float64, requires_grad=True)
    y = torch.randn(7, 16, generator=g, dtype=torch.float64, requires_grad=True)
    d = EuclideanDistance()
    torch.testing.assert_close(d(x, y), torch.linalg.norm(x - y, dim=-1))
    assert torch.autograd.gradcheck(d, (x[0, :3], y[:3]))


def test_euclidean_zero_with_zero_gradient_at_diagonal() -> None:
    x = torch.randn(6, 16, generator=_gen(11), requires_grad=True)
    y = x.detach().clone().requires_grad_(True)
    y.data[0] += 1.0  # one non-degenerate row
    d = EuclideanDistance()(x, y)
    assert torch.equal(d[1:], torch.zeros(5))
    d.sum().backward()
    assert torch.isfinite(x.grad).all() and torch.isfinite(y.grad).all()
    assert torch.equal(x.grad[1:], torch.zeros(5, 16))
    torch.testing.assert_close(x.grad[0], -torch.ones(16) / 4.0)  # (x-y)/||x-y||, ||.|| = 4


def test_squared_distance() -> None:
    g = _gen(12)
    x = torch.randn(4, 3, 8, generator=g)
    y = torch.randn(3, 8, generator=g)
    sq = SquaredDistance()
    torch.testing.assert_close(sq(x, y), ((x - y) ** 2).sum(-1))
    torch.testing.assert_close(sq(x, y), EuclideanDistance()(x, y) ** 2)
    assert torch.equal(sq(y, y), torch.zeros(3))


# ----------------------------------------------------------------------------- shapes, dtypes


def _all_distances():
    return [EuclideanDistance(), SquaredDistance(), IQE(4, 8), IQE(8, 4, reduction="sum")]


@pytest.mark.parametrize("dist", _all_distances(), ids=lambda m: type(m).__name__)
@pytest.mark.parametrize("chunk_size", [None, 1, 3, 100])
def test_pairwise_matches_forward(dist: torch.nn.Module, chunk_size: int | None) -> None:
    g = _gen(13)
    x = torch.randn(5, 32, generator=g)
    y = torch.randn(7, 32, generator=g)
    p = dist.pairwise(x, y, chunk_size=chunk_size)
    assert p.shape == (5, 7)
    expected = torch.stack([torch.stack([dist(x[i], y[j]) for j in range(7)]) for i in range(5)])
    torch.testing.assert_close(p, expected)
    torch.testing.assert_close(p, dist(x[:, None], y[None]))


@pytest.mark.parametrize("dist", _all_distances(), ids=lambda m: type(m).__name__)
def test_broadcast_shapes(dist: torch.nn.Module) -> None:
    g = _gen(14)
    b, n = 3, 5
    assert dist(torch.randn(b, 32, generator=g), torch.randn(b, 32, generator=g)).shape == (b,)
    out = dist(torch.randn(b, 1, 32, generator=g), torch.randn(1, n, 32, generator=g))
    assert out.shape == (b, n)
    assert dist(torch.randn(32, generator=g), torch.randn(32, generator=g)).shape == ()


@pytest.mark.parametrize("dist", _all_distances(), ids=lambda m: type(m).__name__)
def test_dtypes(dist: torch.nn.Module) -> None:
    g = _gen(15)
    x = torch.randn(8, 32, generator=g)
    y = torch.randn(8, 32, generator=g)
    out = dist(x.bfloat16(), y.bfloat16())
    assert out.dtype == torch.float32 and torch.isfinite(out).all()
    torch.testing.assert_close(out, dist(x.bfloat16().float(), y.bfloat16().float()))
    assert dist(x.half(), y).dtype == torch.float32
    assert dist(x.double(), y.double()).dtype == torch.float64


# ----------------------------------------------------------------------------- factory, errors


def test_make_distance() -> None:
    assert isinstance(make_distance("euclidean", 32), EuclideanDistance)
    assert isinstance(make_distance("Squared", 32), SquaredDistance)
    iqe = make_distance("iqe", 512)
    assert isinstance(iqe, IQE)
    assert (iqe.num_components, iqe.dim_per_component, iqe.input_dim) == (64, 8, 512)
    assert iqe.reduction == "maxmean"
    iqe = make_distance("iqe", 2048, num_components=64, reduction="sum")
    assert (iqe.num_components, iqe.dim_per_component) == (64, 32)
    iqe = make_distance("iqe", 64, dim_per_component=16, alpha_init=0.0)
    assert iqe.num_components == 4 and iqe.alpha.item() == 0.5


def test_errors() -> None:
    x = torch.randn(4, 32)
    with pytest.raises(ValueError, match=r"expects input size .*= 512, got 32"):
        IQE(64, 8)(x, x)
    with pytest.raises(ValueError, match=r"last dims of x and y must match.*\(4, 32\).*\(4, 16\)"):
        EuclideanDistance()(x, torch.randn(4, 16))
    with pytest.raises(ValueError, match="last dims"):
        IQE(4, 8)(x, torch.randn(4, 16))
    with pytest.raises(ValueError, match="do not broadcast"):
        SquaredDistance()(x, torch.randn(3, 32))
    with pytest.raises(
        ValueError, match=r"unknown IQE reduction 'median'.*maxmean, sum, mean, max"
    ):
        IQE(4, 8, reduction="median")
    with pytest.raises(ValueError, match=r"unknown distance 'cosine'.*euclidean, squared, iqe"):
        make_distance("cosine", 32)
    with pytest.raises(ValueError, match=r"latent_dim.*3\*8 = 24 != 30"):
        make_distance("iqe", 30)
    with pytest.raises(ValueError, match="latent_dim"):
        make_distance("iqe", 64, num_components=4, dim_per_component=8)
    with pytest.raises(ValueError, match="takes no options"):
        make_distance("euclidean", 32, reduction="sum")
    with pytest.raises(ValueError, match="pairwise expects"):
        IQE(4, 8).pairwise(torch.randn(2, 3, 32), torch.randn(3, 32))
    with pytest.raises(ValueError, match="chunk_size"):
        IQE(4, 8).pairwise(x, x, chunk_size=0)


def test_euclidean_propagates_nan_instead_of_hiding_it():
    x = torch.full((3, 4), float("nan"))
    assert torch.isnan(EuclideanDistance()(x, torch.zeros(3, 4))).all()
