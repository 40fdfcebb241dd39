"""Evaluation metrics: success-rate intervals and the value-quality correlation (beyond the paper)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

import torch


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate (well-behaved at 0 and 1)."""
    if n <= 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z**2 / n
    centre = (p + z**2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / denom
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends, not 1 - 1e-16
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return (lo, hi)


def pooled_successes(
    runs: Iterable[Mapping[str, Any]], rate: str = "success", episodes: str = "episodes"
) -> tuple[int, int]:
    """``(successes, episodes)`` of runs, their episodes pooled: each run a mapping with its
    success ``rate`` (a fraction of its ``episodes``)."""
    runs = list(runs)
    return sum(round(r[rate] * r[episodes]) for r in runs), sum(r[episodes] for r in runs)


def two_proportion_z(k1: int, n1: int, k2: int, n2: int) -> float:
    """The pooled two-proportion z statistic of success rates ``k1 / n1`` against ``k2 / n2``
    (|z| >= 1.96: different at the 5 % level; 0 when both rates are 0 or both 1)."""
    if n1 <= 0 or n2 <= 0:
        raise ValueError(f"two_proportion_z needs episodes on both sides, got n1={n1}, n2={n2}")
    p = (k1 + k2) / (n1 + n2)
    se = math.sqrt(p * (1 - p) * (1 / n1 + 1 / n2))
    return (k1 / n1 - k2 / n2) / se if se > 0 else 0.0


def pearson(x: torch.Tensor, y: torch.Tensor) -> float:
    """Pearson correlation of two 1-D tensors."""
    x, y = x.double() - x.double().mean(), y.double() - y.double().mean()
    return float((x * y).sum() / (x.norm() * y.norm()).clamp_min(1e-300))


def _ranks(x: torch.Tensor) -> torch.Tensor:
    """Average ranks (ties share the mean rank), as in Spearman's definition."""
    x = x.double()
    order = torch.argsort(x)
    ranks = torch.empty_like(x)
    ranks[order] = torch.arange(len(x), dtype=torch.double)
    _, inverse, counts = torch.unique(x, return_inverse=True, return_counts=True)
    sums = torch.zeros(len(counts), dtype=torch.double).index_add_(0, inverse, ranks)
    return (sums / counts)[inverse]


def spearman(x: torch.Tensor, y: torch.Tensor) -> float:
    """Spearman rank correlation of two 1-D tensors."""
    return pearson(_ranks(x), _ranks(y))


def linear_probe_r2(
    latents: torch.Tensor,
    targets: torch.Tensor,
    train_fraction: float = 2 / 3,
    ridge: float = 1e-2,
) -> list[float]:
    """Held-out R² of a ridge-regression probe from latents to each target coordinate.

    The first ``train_fraction`` of the rows fits ``targets ≈ [latents, 1] W`` (features and
    targets standardised, ridge penalty ``ridge`` per row), the rest measures
    ``R² = 1 - SSE / SST`` per target column: 1 when a coordinate is a linear function of the
    latents, about 0 (or below) when the latents carry none of it linearly.

    Args:
        latents: float [N, D].
        targets: [N, K] (or [N]) numbers.
        train_fraction: the fraction of rows that fits the probe, in (0, 1).
        ridge: the ridge penalty (>= 0), scaled by the number of fitting rows.

    Returns:
        K held-out R² values.
    """
    if latents.ndim != 2:
        raise ValueError(f"latents must have shape [N, D], got {list(latents.shape)}")
    targets = targets[:, None] if targets.ndim == 1 else targets
    if targets.ndim != 2 or targets.shape[0] != latents.shape[0]:
        raise ValueError(
            f"targets must have shape [N, K] with N = {latents.shape[0]}, got {list(targets.shape)}"
        )
    if not 0 < train_fraction < 1:
        raise ValueError(f"train_fraction must lie in (0, 1), got {train_fraction}")
    n = latents.shape[0]
    n_fit = int(n * train_fraction)
    if n_fit < 2 or n - n_fit < 2:
        raise ValueError(f"need at least 2 fitting and 2 held-out rows, got {n} rows")

    def standardise(x: torch.Tensor) -> torch.Tensor:
        x = x.double()
        return (x - x[:n_fit].mean(0)) / x[:n_fit].std(0).clamp_min(1e-8)

    x, y = standardise(latents), standardise(targets)
    x = torch.cat([x, torch.ones(n, 1, dtype=x.dtype)], dim=1)
    fit, held = slice(0, n_fit), slice(n_fit, n)
    gram = x[fit].T @ x[fit] + ridge * n_fit * torch.eye(x.shape[1], dtype=x.dtype)
    weights = torch.linalg.solve(gram, x[fit].T @ y[fit])
    residual = (x[held] @ weights - y[held]).pow(2).sum(0)
    total = (y[held] - y[held].mean(0)).pow(2).sum(0).clamp_min(1e-12)
    return (1 - residual / total).tolist()
