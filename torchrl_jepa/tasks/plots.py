"""What the tasks' plots share (PNG, matplotlib's Agg backend): an atomic figure save and a grid
of evaluation episodes over their layouts. Each task draws its own layout
(``torchrl_jepa.tasks.wall.plots``, ``torchrl_jepa.tasks.maze.plots``).

matplotlib is an optional dependency (the ``recipes`` extra); a task imports its plots when it
first draws one, so ``import torchrl_jepa`` never loads it.
"""

from __future__ import annotations

import math
import os

try:
    import matplotlib
except ImportError as err:  # pragma: no cover - the extra is installed where tests run
    raise ImportError(
        "plots need matplotlib, in the recipes extra: pip install torchrl-jepa[recipes]"
    ) from err

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

__all__ = ["plot_episodes", "plt", "save_figure"]


def save_figure(fig, path: str | os.PathLike) -> str:
    """Write ``fig`` to ``path`` (through a temporary file: never a half-written PNG), close it."""
    path = os.fspath(path)
    tmp = f"{path}.tmp.png"
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def plot_episodes(draw, positions, layouts, goals, success, path, max_episodes, title) -> str:
    """The first ``max_episodes`` episodes, each over its layout (``draw(ax, layout)``): start
    (circle), goal (star), path; green = success."""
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
    return save_figure(fig, path)
