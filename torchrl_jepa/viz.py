"""Plots a person would rather look at: trajectories, value landscapes, training curves (PNG)."""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from torchrl_jepa.envs import maze, wall  # noqa: E402


def _save(fig, path: str | os.PathLike) -> str:
    path = os.fspath(path)
    tmp = f"{path}.tmp.png"
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _draw_walls(ax, layout: torch.Tensor) -> None:
    walls = wall.render_walls(layout.reshape(1, 2))[0].numpy()
    ax.imshow(
        np.ma.masked_equal(walls, 0),
        cmap="Greys",
        vmin=0,
        vmax=300,
        origin="upper",
        extent=(-0.5, 63.5, 63.5, -0.5),
    )
    ax.set_xlim(-0.5, 63.5)
    ax.set_ylim(63.5, -0.5)
    ax.set_xticks([])
    ax.set_yticks([])


def _draw_maze(ax, cells: torch.Tensor) -> None:
    grid = np.ones((maze.MAP_SIZE, maze.MAP_SIZE))
    grid[1:-1, 1:-1] = ~np.asarray(cells, dtype=bool)
    h = maze.HALF
    ax.imshow(np.ma.masked_equal(grid, 0), cmap="Greys", vmin=0, vmax=1.6, extent=(-h, h, -h, h))
    ax.set_xlim(-h, h)
    ax.set_ylim(-h, h)
    ax.set_xticks([])
    ax.set_yticks([])


def _plot_episodes(draw, positions, layouts, goals, success, path, max_episodes, title) -> str:
    n = min(max_episodes, len(positions))
    cols = min(4, n)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(2.6 * cols, 2.6 * rows), squeeze=False)
    for i, ax in enumerate(axes.flat):
        if i >= n:
            ax.axis("off")
            continue
        draw(ax, layouts[i])
        color = "tab:green" if bool(success[i]) else "tab:red"
        p = positions[i].numpy()
        ax.plot(p[:, 0], p[:, 1], "-", color=color, lw=1.2)
        ax.plot(p[0, 0], p[0, 1], "o", color="tab:blue", ms=5)
        ax.plot(float(goals[i, 0]), float(goals[i, 1]), "*", color="gold", mec="k", ms=10)
        ax.set_title("success" if bool(success[i]) else "failure", fontsize=8, color=color)
    rate = float(success.float().mean())
    fig.suptitle(
        f"{title} success {rate:.2f} over {len(success)} episodes (first {n} shown)", fontsize=10
    )
    return _save(fig, path)


def plot_wall_trajectories(
    positions: torch.Tensor,
    layouts: torch.Tensor,
    goals: torch.Tensor,
    success: torch.Tensor,
    path: str | os.PathLike,
    max_episodes: int = 16,
    title: str = "",
) -> str:
    """Episodes drawn over their layouts: start (circle), goal (star), path; green = success.

    Args:
        positions: float [E, T+1, 2]; layouts: long [E, 2]; goals: float [E, 2]; success: bool [E].
    """
    return _plot_episodes(
        _draw_walls, positions, layouts, goals, success, path, max_episodes, title
    )


def plot_maze_trajectories(
    positions: torch.Tensor,
    layouts: torch.Tensor,
    goals: torch.Tensor,
    success: torch.Tensor,
    path: str | os.PathLike,
    max_episodes: int = 16,
    title: str = "",
) -> str:
    """Maze episodes over their layouts (world coordinates, walls grey), as
    :func:`plot_wall_trajectories`.

    Args:
        positions: float [E, T+1, 2]; layouts: bool [E, 4, 4] open cells; goals: float [E, 2];
        success: bool [E].
    """
    return _plot_episodes(_draw_maze, positions, layouts, goals, success, path, max_episodes, title)


@torch.no_grad()
def plot_value_landscape(
    encode: Callable[[torch.Tensor], torch.Tensor],
    distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    layout: Sequence[int] | torch.Tensor,
    goals: torch.Tensor,
    path: str | os.PathLike,
    step: float = 1.0,
) -> str:
    """−V(s, g) = d(E(s), E(g)) over a grid of agent positions, beside the true shortest-path
    distance, for each goal; walls drawn. It shows whether the learned distance goes around
    the wall through the door.

    Args:
        encode: ``pixels uint8 [N, 2, 64, 64] -> z [N, D]``; distance: ``(z_s, z_g) -> d [N]``.
        layout: ``(wall_x, door_y)``; goals: float [G, 2] free positions.
    """
    layout = torch.as_tensor(layout).reshape(1, 2)
    coords = torch.arange(wall.FREE_LO + 0.5, wall.FREE_HI, step)
    xx, yy = torch.meshgrid(coords, coords, indexing="xy")
    grid = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)
    free = wall.is_free(grid, layout.expand(len(grid), 2))
    lay = layout.expand(len(grid), 2)
    z = torch.cat(
        [
            encode(wall.render(grid[i : i + 1024], lay[i : i + 1024]))
            for i in range(0, len(grid), 1024)
        ]
    )
    fig, axes = plt.subplots(len(goals), 2, figsize=(7, 3.2 * len(goals)), squeeze=False)
    lo, hi = float(coords[0]) - step / 2, float(coords[-1]) + step / 2
    extent = (lo, hi, hi, lo)
    for row, goal in enumerate(goals):
        zg = encode(wall.render(goal.reshape(1, 2), layout))
        learned = distance(z, zg.expand_as(z)).float().cpu()
        true = wall.geodesic_distance(grid, goal.expand_as(grid), lay)
        for col, (values, name) in enumerate(
            ((learned, "learned −V(s, g)"), (true, "true shortest path"))
        ):
            ax = axes[row, col]
            img = np.ma.masked_array(
                values.reshape(xx.shape).numpy(), ~free.reshape(xx.shape).numpy()
            )
            im = ax.imshow(img, cmap="viridis", extent=extent, origin="upper")
            ax.contour(coords.numpy(), coords.numpy(), img, levels=12, colors="w", linewidths=0.5)
            _draw_walls(ax, layout[0])
            ax.plot(float(goal[0]), float(goal[1]), "*", color="gold", mec="k", ms=12)
            ax.set_title(name, fontsize=9)
            fig.colorbar(im, ax=ax, fraction=0.046)
    return _save(fig, path)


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
    return _save(fig, path)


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
    return _save(fig, path)
