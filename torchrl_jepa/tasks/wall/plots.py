"""The Wall task's plots: evaluation episodes over their layouts, the value landscape (PNG)."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence

import numpy as np
import torch

from torchrl_jepa.tasks.plots import plot_episodes, plt, save_figure
from torchrl_jepa.tasks.wall import sim as wall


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
    return plot_episodes(_draw_walls, positions, layouts, goals, success, path, max_episodes, title)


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
    return save_figure(fig, path)
