"""``results/stochastic.png``: success and value quality against σ per approach beside the
planner's ceiling, and the door variant's bars."""

from __future__ import annotations

from pathlib import Path

from torchrl_jepa.experiment.stochastic.hypothesis import ceiling_of
from torchrl_jepa.experiment.stochastic.records import (
    APPROACHES,
    IQL,
    door_runs,
    noise_curves,
    pooled,
)
from torchrl_jepa.metrics import wilson_interval


def plot(records: list[dict], path: Path, ceiling_rows: list[dict] | None = None) -> Path:
    """Success and value quality against σ per approach (95 % Wilson interval of the pooled
    episodes; Spearman's spread over seeds) beside the planner's ceiling (:func:`ceiling_of`),
    and the door variant's success (all episodes, the solvable ones) and Spearmans."""
    from torchrl_jepa.tasks.plots import plt, save_figure

    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    curves = noise_curves(records)
    at = sorted({r["noise"] for r in ceiling_rows or []})
    if at:
        axes[0].plot(at, [ceiling_of(ceiling_rows, x) for x in at], ":", color="0.5", lw=2,
                     label="ceiling (true model)")  # fmt: skip
    for a in APPROACHES:
        if not curves.get(a):
            continue
        xs = sorted(curves[a])
        rates = [pooled(curves[a][x])[0] / pooled(curves[a][x])[1] for x in xs]
        lo_hi = [wilson_interval(*pooled(curves[a][x])) for x in xs]
        err = [[r - lo for r, (lo, _) in zip(rates, lo_hi, strict=True)],
               [hi - r for r, (_, hi) in zip(rates, lo_hi, strict=True)]]  # fmt: skip
        style = "o-" if a in IQL else "s--"
        axes[0].errorbar(xs, rates, yerr=err, fmt=style, capsize=3, label=a)
        rho = [[r["spearman"] for r in curves[a][x] if r["spearman"] is not None] for x in xs]
        keep = [i for i, v in enumerate(rho) if v]
        axes[1].plot([xs[i] for i in keep], [sum(rho[i]) / len(rho[i]) for i in keep], style,
                     label=a)  # fmt: skip
    for ax, ylabel in zip(
        axes[:2], ("planning success", "Spearman (noiseless geodesic)"), strict=True
    ):
        ax.set_xlabel("step noise σ (px)")
        ax.set_ylabel(ylabel)
        ax.set_ylim(0, 1.02)
        if curves:
            ax.legend(fontsize=8)
        else:
            ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
    groups = list(door_runs(records).items())
    names = [f"{a}\nτ {t:g}" if t is not None else a for (a, t, _), _ in groups]
    width = 0.2
    for i, (key, label) in enumerate(
        (
            ("success", "success"),
            ("success_solvable", "success, solvable"),
            ("spearman", "Spearman open"),
            ("spearman_expected", "Spearman expected"),
        )
    ):
        values = [
            sum(v) / len(v) if (v := [r[key] for r in runs if r.get(key) is not None]) else 0.0
            for _, runs in groups
        ]
        axes[2].bar([j + (i - 1.5) * width for j in range(len(groups))], values, width, label=label)
    axes[2].set_xticks(range(len(groups)), names, fontsize=8)
    axes[2].set_ylim(0, 1.25)  # room for the legend above the bars
    axes[2].set_title("door closed, unseen" + (f" (p = {groups[0][0][2]:g})" if groups else ""))
    if groups:
        axes[2].legend(fontsize=8, ncol=2, loc="upper center")
    else:
        axes[2].text(0.5, 0.5, "not run", ha="center", va="center", transform=axes[2].transAxes)
    fig.suptitle("Stochastic Wall (WB, fixed layout)")
    path.parent.mkdir(parents=True, exist_ok=True)
    return Path(save_figure(fig, path))
