"""The Maze task's plots: evaluation episodes over their layouts (PNG)."""

from __future__ import annotations

import os

import numpy as np
import torch

from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.plots import plot_episodes


def _draw_maze(ax, cells: torch.Tensor) -> None:
    grid = np.ones((maze.MAP_SIZE, maze.MAP_SIZE))
    grid[1:-1, 1:-1] = ~np.asarray(cells, dtype=bool)
    h = maze.HALF
    ax.imshow(np.ma.masked_equal(grid, 0), cmap="Greys", vmin=0, vmax=1.6, extent=(-h, h, -h, h))
    ax.set_xlim(-h, h)
    ax.set_ylim(-h, h)
    ax.set_xticks([])
    ax.set_yticks([])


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
    return plot_episodes(_draw_maze, positions, layouts, goals, success, path, max_episodes, title)
