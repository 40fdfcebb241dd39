"""The paper's hypothesis checked with the numbers: each approach's drop from σ = 0, the
difference of two approaches' drops with its z, the level where the approaches separate most,
the door variant's gaps and its optimism verdict, the planner's ceiling at σ."""

from __future__ import annotations

import math

from torchrl_jepa.experiment.stochastic.records import (
    APPROACHES,
    IQL,
    PREDICTION,
    door_runs,
    noise_curves,
    pooled,
    solvable,
)
from torchrl_jepa.metrics import two_proportion_z

Z_CRITICAL = 1.96  # |z| from which a difference counts as beyond noise (5 %, two-sided)


def separating_level(records: list[dict]) -> float | None:
    """The σ > 0 where the approaches' robustness differs most: the spread (max - min) of their
    drops from σ = 0 (seed 0 at σ against σ = 0 pooled over seeds), of the levels every approach
    has run; None before that. Drops, not successes: at σ = 0 the approaches already differ
    (pred_VCReg's 0.60 against the VF family's 0.98), and that gap says nothing of the noise."""
    curves = noise_curves(records)
    if not curves or any(0.0 not in curves[a] for a in APPROACHES):
        return None
    levels = set.intersection(*(set(curves[a]) for a in APPROACHES))
    spread = {}
    for level in sorted(x for x in levels if x > 0):
        first = [[r for r in curves[a][level] if r["seed"] == 0] for a in APPROACHES]
        if all(first):
            drops = [
                drop_z(curves[a][0.0], runs[:1])[0]
                for a, runs in zip(APPROACHES, first, strict=True)
            ]
            spread[level] = max(drops) - min(drops)
    return max(spread, key=lambda x: (spread[x], x)) if spread else None


def drop_z(clean: list[dict], noisy: list[dict]) -> tuple[float, float]:
    """``(drop, z)``: success at σ = 0 minus at σ, and its two-proportion z (pooled episodes)."""
    (k0, n0), (k1, n1) = pooled(clean), pooled(noisy)
    return k0 / n0 - k1 / n1, two_proportion_z(k0, n0, k1, n1)


def difference_of_drops_z(iql: tuple[list, list], pred: tuple[list, list]) -> tuple[float, float]:
    """``(gap, z)``: the IQL approach's drop minus the prediction-based one's (> 0: prediction
    is the more robust, the paper's hypothesis) and its z over the four independent
    proportions (unpooled variances; 0 when all four are 0 or 1)."""
    rates, var = [], 0.0
    for runs in (*iql, *pred):
        k, n = pooled(runs)
        rates.append(k / n)
        var += (k / n) * (1 - k / n) / n
    gap = (rates[0] - rates[1]) - (rates[2] - rates[3])
    return gap, (gap / math.sqrt(var) if var > 0 else 0.0)


def robustness_gaps(records: list[dict]) -> list[dict]:
    """Per σ > 0 and pair (IQL approach, prediction-based approach) with both curves at 0 and σ:
    ``gap`` (drop of IQL minus drop of the other), its ``z`` and the ``verdict``."""
    curves, out = noise_curves(records), []
    levels = sorted({x for c in curves.values() for x in c if x > 0})
    for level in levels:
        for a in IQL:
            for b in PREDICTION:
                if not all(x in curves[y] for y in (a, b) for x in (0.0, level)):
                    continue
                gap, z = difference_of_drops_z(
                    (curves[a][0.0], curves[a][level]), (curves[b][0.0], curves[b][level])
                )
                if abs(z) < Z_CRITICAL:
                    verdict = "within noise"
                else:
                    verdict = "supports the hypothesis" if gap > 0 else "against the hypothesis"
                    gain = -drop_z(curves[b][0.0], curves[b][level])[0]
                    if gap > 0 and gain > 0:  # not the IQL value's loss: the other one's gain
                        verdict += f"; {b} gains with the noise ({gain:+.2f})"
                out.append({"noise": level, "iql": a, "prediction": b, "gap": gap, "z": z,
                            "verdict": verdict})  # fmt: skip
    return out


def door_gaps(records: list[dict]) -> list[dict]:
    """Per door group of an IQL approach and of a prediction-based one (same p): the drop of
    each from its own door-open σ = 0 cell on the solvable episodes (a closed door makes the
    others unsolvable for everyone), the IQL one's minus the other's (``gap`` > 0: the
    prediction-based one is the more robust) and its ``z``."""
    curves, groups, out = noise_curves(records), door_runs(records), []
    for (a, tau, p), iql_runs in groups.items():
        for (b, _, q), pred_runs in groups.items():
            if a not in IQL or b not in PREDICTION or q != p:
                continue
            if not (0.0 in curves[a] and 0.0 in curves[b] and solvable(iql_runs)
                    and solvable(pred_runs)):  # fmt: skip
                continue
            gap, z = difference_of_drops_z(
                (curves[a][0.0], solvable(iql_runs)), (curves[b][0.0], solvable(pred_runs))
            )
            out.append({"iql": a, "expectile": tau, "prediction": b, "door_closed": p,
                        "gap": gap, "z": z})  # fmt: skip
    return out


def optimism(runs: list[dict]) -> str | None:
    """Whether the runs' mean cross ratio is nearer the optimistic value's 1 or the expected
    cost's (None without both)."""
    ratio = [r["cross_ratio"] for r in runs if r.get("cross_ratio") is not None]
    expected = [
        r["cross_ratio_expected"] for r in runs if r.get("cross_ratio_expected") is not None
    ]
    if not ratio or not expected:
        return None
    ratio_mean, expected_mean = sum(ratio) / len(ratio), sum(expected) / len(expected)
    nearer = "optimistic" if abs(ratio_mean - 1) < abs(ratio_mean - expected_mean) else "expected"
    return (
        f"cross ratio {ratio_mean:.2f}, nearer the {nearer} value's (1 against {expected_mean:.2f})"
    )


def ceiling_of(rows: list[dict] | None, noise: float) -> float | None:
    """Row (a)'s success at σ: the expected-cost planner's where it ran, else the mean path's."""
    at = {r["planner"]: r["success"] for r in rows or [] if r["noise"] == noise}
    return at.get("expected cost", at.get("mean path"))
