"""Maze layouts of the PointMaze task (paper §4.1 "Maze", PLDM's diverse PointMaze).

A layout is a 4×4 grid of cells, ``cells`` bool ``[4, 4]`` (True = open), with 8 or 9 open cells
(50–60 %) that are 4-connected. Surrounded by a one-cell wall border it becomes the 6×6
gymnasium-robotics ``maze_map`` (1 = wall, 0 = free). World coordinates are gymnasium-robotics':
cell size 1, the map spans ``[-3, 3]²``, map row 0 is at the top (``+y``).

Everything here is plain numpy and deterministic from a seed; the MuJoCo env is in
:mod:`torchrl_jepa.tasks.maze.env`.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = [
    "GRID",
    "MAP_SIZE",
    "MIN_CELL_DISTANCE",
    "OPEN_CELLS",
    "cell_center",
    "cell_distances",
    "cell_of",
    "eval_layouts",
    "is_free",
    "maze_map",
    "sample_layout",
    "sample_position_in_cell",
    "sample_start_goal",
    "train_layouts",
    "validate_layout",
]

GRID = 4  # interior cells per side
MAP_SIZE = GRID + 2  # with the wall border
HALF = MAP_SIZE / 2  # the map spans [-HALF, HALF]^2
OPEN_CELLS = (8, 9)  # 50-60 % of 16
MIN_CELL_DISTANCE = 3  # start/goal cells at least this far apart on the cell graph
AGENT_RADIUS = 0.1  # PointMaze's particle geom
MAX_SPEED = 5.0  # the bound of a target-velocity action
EPISODE_LENGTH = 200  # time limit of an evaluation episode (PLDM, the paper)
TRAIN_LAYOUT_SEED = 0
EVAL_LAYOUT_SEED = 1


def validate_layout(cells) -> np.ndarray:
    """Check a layout and return it as bool ``[4, 4]``.

    Raises:
        ValueError: wrong shape, an open fraction outside 8–9 cells, or open cells that are not
            all connected (some start/goal pair would have no path).
    """
    arr = np.asarray(cells)
    if arr.shape != (GRID, GRID):
        raise ValueError(f"a maze layout must have shape [{GRID}, {GRID}], got {list(arr.shape)}")
    if not np.isin(arr, (0, 1)).all():
        raise ValueError("a maze layout holds 0 (wall) or 1 (open) per cell")
    arr = arr.astype(bool)
    n_open = int(arr.sum())
    if n_open not in OPEN_CELLS:
        raise ValueError(f"a maze layout must have {OPEN_CELLS} open cells, got {n_open}")
    dist = cell_distances(arr)
    open_idx = np.flatnonzero(arr.reshape(-1))
    if (dist[np.ix_(open_idx, open_idx)] < 0).any():
        raise ValueError(
            "the open cells of this maze layout are not connected: some start/goal pairs have no path"
        )
    return arr


def sample_layout(rng: np.random.Generator) -> np.ndarray:
    """A random layout: 8 or 9 open cells grown as a 4-connected region from a random cell."""
    target = int(rng.choice(OPEN_CELLS))
    cells = np.zeros((GRID, GRID), dtype=bool)
    r, c = divmod(int(rng.integers(GRID * GRID)), GRID)
    cells[r, c] = True
    while cells.sum() < target:
        frontier = sorted(
            {
                (rr, cc)
                for r, c in zip(*np.nonzero(cells), strict=True)
                for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1))
                if 0 <= rr < GRID and 0 <= cc < GRID and not cells[rr, cc]
            }
        )
        rr, cc = frontier[int(rng.integers(len(frontier)))]
        cells[rr, cc] = True
    return validate_layout(cells)


def _distinct_layouts(n: int, seed: int, exclude: list[np.ndarray]) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    seen = {c.tobytes() for c in exclude}
    out: list[np.ndarray] = []
    for _ in range(10_000 * max(n, 1)):
        if len(out) == n:
            return out
        cells = sample_layout(rng)
        if cells.tobytes() not in seen:
            seen.add(cells.tobytes())
            out.append(cells)
    raise RuntimeError(f"could not draw {n} distinct layouts")


def train_layouts(n: int = 5, seed: int = TRAIN_LAYOUT_SEED) -> list[np.ndarray]:
    """The fixed training layouts: ``n`` distinct layouts drawn from ``seed``."""
    return _distinct_layouts(n, seed, exclude=[])


def eval_layouts(n: int = 40, seed: int = EVAL_LAYOUT_SEED, train: int = 5) -> list[np.ndarray]:
    """``n`` distinct evaluation layouts, none equal (as a map) to any of the training layouts."""
    return _distinct_layouts(n, seed, exclude=train_layouts(train))


#: the split of :func:`train_layouts` for model selection (``task.split=validation``): the data
#: of the other training layouts, evaluation on these (the held-out layouts in neither)
VALIDATION_LAYOUTS = (0,)
SPLITS = ("test", "validation")


def split_layouts(split: str, part: str, num_eval: int = 40) -> list[np.ndarray]:
    """The layouts of ``split`` (``"test"``: the paper's protocol; ``"validation"``: model
    selection) for ``part`` ``"train"`` (the data) or ``"eval"`` (the evaluation problems)."""
    if split not in SPLITS:
        raise ValueError(f"split must be one of {list(SPLITS)}, got {split!r}")
    if part not in ("train", "eval"):
        raise ValueError(f"part must be 'train' or 'eval', got {part!r}")
    train = train_layouts()
    if split == "test":
        return train if part == "train" else eval_layouts(num_eval)
    held = set(VALIDATION_LAYOUTS)
    return [c for i, c in enumerate(train) if (i in held) == (part == "eval")]


def maze_map(cells) -> list[list[int]]:
    """The gymnasium-robotics ``maze_map`` (6×6, 1 = wall, 0 = free) of a layout."""
    cells = validate_layout(cells)
    grid = np.ones((MAP_SIZE, MAP_SIZE), dtype=int)
    grid[1:-1, 1:-1] = ~cells
    return grid.tolist()


def cell_distances(cells) -> np.ndarray:
    """All-pairs shortest-path lengths on the 4-connected graph of open cells.

    Returns:
        int ``[16, 16]`` indexed by ``r * 4 + c``; -1 where unreachable or a cell is closed.
    """
    cells = np.asarray(cells, dtype=bool)
    n = GRID * GRID
    dist = np.full((n, n), -1, dtype=int)
    for start in range(n):
        if not cells.reshape(-1)[start]:
            continue
        dist[start, start] = 0
        queue = deque([start])
        while queue:
            cur = queue.popleft()
            r, c = divmod(cur, GRID)
            for rr, cc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
                nxt = rr * GRID + cc
                if 0 <= rr < GRID and 0 <= cc < GRID and cells[rr, cc] and dist[start, nxt] < 0:
                    dist[start, nxt] = dist[start, cur] + 1
                    queue.append(nxt)
    return dist


def cell_center(cell) -> np.ndarray:
    """World ``(x, y)`` of the centre of interior cell(s) ``(row, col)``: ``[..., 2] -> [..., 2]``."""
    rc = np.asarray(cell, dtype=float)
    return np.stack([rc[..., 1] + 1.5 - HALF, HALF - rc[..., 0] - 1.5], axis=-1)


def cell_of(xy) -> np.ndarray:
    """Interior cell ``(row, col)`` (int, may be outside ``[0, 4)`` in the border) of ``[..., 2]``."""
    xy = np.asarray(xy, dtype=float)
    col = np.floor(xy[..., 0] + HALF).astype(int) - 1
    row = np.floor(HALF - xy[..., 1]).astype(int) - 1
    return np.stack([row, col], axis=-1)


def is_free(xy, cells, radius: float = 0.0) -> np.ndarray:
    """Whether the disc of ``radius`` around each position ``[..., 2]`` lies in open cells."""
    cells = np.asarray(cells, dtype=bool)
    xy = np.asarray(xy, dtype=float)
    padded = np.zeros((MAP_SIZE, MAP_SIZE), dtype=bool)
    padded[1:-1, 1:-1] = cells
    free = np.ones(xy.shape[:-1], dtype=bool)
    for dx in (-radius, radius):
        for dy in (-radius, radius):
            rc = cell_of(xy + np.array([dx, dy])) + 1
            inside = ((rc >= 0) & (rc < MAP_SIZE)).all(-1)
            rc = np.clip(rc, 0, MAP_SIZE - 1)
            free &= inside & padded[rc[..., 0], rc[..., 1]]
    return free


def sample_position_in_cell(cell, rng: np.random.Generator, margin: float = 0.2) -> np.ndarray:
    """A position uniform in the cell ``(row, col)``, ``margin`` away from its edges."""
    half = 0.5 - margin
    return cell_center(cell) + rng.uniform(-half, half, size=2)


def sample_start_goal(
    cells, rng: np.random.Generator, min_distance: int = MIN_CELL_DISTANCE, margin: float = 0.2
) -> tuple[np.ndarray, np.ndarray]:
    """Start and goal positions ``[2]`` in open cells at least ``min_distance`` cells apart.

    Raises:
        ValueError: no pair of open cells is that far apart in this layout.
    """
    cells = validate_layout(cells)
    dist = cell_distances(cells)
    pairs = np.argwhere(dist >= min_distance)
    if len(pairs) == 0:
        raise ValueError(
            f"no two open cells of this layout are >= {min_distance} cells apart (max {dist.max()})"
        )
    start, goal = pairs[int(rng.integers(len(pairs)))]
    return (
        sample_position_in_cell(divmod(int(start), GRID), rng, margin),
        sample_position_in_cell(divmod(int(goal), GRID), rng, margin),
    )
