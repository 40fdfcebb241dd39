"""The harness's plots of a run: training curves and the training-length curve (PNG). The tasks'
own plots (trajectories, value landscapes) are in their folders (``torchrl_jepa.tasks.*.plots``)."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from torchrl_jepa.tasks.plots import plt, save_figure


def plot_training_curves(history: Sequence[dict[str, float]], path: str | os.PathLike) -> str:
    """Every ``loss_*`` term (log scale where positive) and the learning rate against the step."""
    keys = sorted({k for m in history for k in m if k.startswith("loss")})
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    steps = np.array([m["step"] for m in history])
    for k in keys:
        vals = np.array([m.get(k, np.nan) for m in history], dtype=float)
        axes[0].plot(steps, vals, label=k, lw=1)
    if all(np.nanmin([m.get(k, np.nan) for m in history]) > 0 for k in keys if k != "loss"):
        axes[0].set_yscale("log")
    axes[0].set_xlabel("gradient step")
    axes[0].legend(fontsize=7)
    axes[0].set_title("losses")
    axes[1].plot(steps, [m["lr"] for m in history], color="k", lw=1)
    axes[1].set_xlabel("gradient step")
    axes[1].set_title("learning rate (per phase)")
    return save_figure(fig, path)


def plot_training_length_curve(
    curve: Sequence[dict], path: str | os.PathLike, title: str = ""
) -> str:
    """Training-length curve: value quality and MPC success against the step of each phase.

    ``curve`` holds points ``{"phase", "step", "value_quality": {...}, "mpc": {...} | absent}``
    (the recipe's ``metrics.json["curve"]``); success is drawn with its 95 % Wilson interval.
    """
    fig, axes = plt.subplots(1, 2, figsize=(11, 3.8))
    phases = list(dict.fromkeys(p["phase"] for p in curve))
    for i, phase in enumerate(phases):
        pts = sorted((p for p in curve if p["phase"] == phase), key=lambda p: p["step"])
        color = f"C{i}"
        with_vq = [p for p in pts if p.get("value_quality")]
        steps = [p["step"] for p in with_vq]
        axes[0].plot(
            steps,
            [p["value_quality"]["spearman"] for p in with_vq],
            "o-",
            color=color,
            label=f"{phase}: all pairs",
        )
        axes[0].plot(
            steps,
            [p["value_quality"]["spearman_cross"] for p in with_vq],
            "s--",
            color=color,
            label=f"{phase}: across the wall",
        )
        with_mpc = [p for p in pts if p.get("mpc")]
        if with_mpc:
            rate = np.array([p["mpc"]["success_rate"] for p in with_mpc])
            low = np.array([p["mpc"]["success_ci95_low"] for p in with_mpc])
            high = np.array([p["mpc"]["success_ci95_high"] for p in with_mpc])
            axes[1].errorbar(
                [p["step"] for p in with_mpc],
                rate,
                yerr=[rate - low, high - rate],
                fmt="o-",
                color=color,
                capsize=3,
                label=phase,
            )
    axes[0].set_xlabel("gradient steps in the phase")
    axes[0].set_ylabel("Spearman(-V, true distance)")
    axes[0].legend(fontsize=7)
    axes[0].set_title("value quality")
    axes[1].set_xlabel("gradient steps in the phase")
    axes[1].set_ylabel("MPC success rate (95% CI)")
    axes[1].set_ylim(0, 1)
    axes[1].legend(fontsize=7)
    axes[1].set_title("planning")
    if title:
        fig.suptitle(title)
    return save_figure(fig, path)
