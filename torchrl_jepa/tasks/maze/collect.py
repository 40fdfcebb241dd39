"""PointMaze offline trajectories (paper appendix "Maze", PLDM's diverse-maze data).

Each trajectory runs in one of the fixed training layouts (``i mod num_layouts``) from a position
uniform in a random open cell with a random initial velocity (uniform angle, norm ~ U[0, 5)).
Actions are independent random target velocities, uniform angle, norm ~ U[0, 5). Frames are
MuJoCo top-down renders, which are the cost (~250 frames/s per process), so trajectories are
produced by worker processes; trajectory ``i`` draws from its own ``default_rng([seed, i])``, so
the data is identical for any number of workers.
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from torchrl_jepa.data.format import trajectory_fields
from torchrl_jepa.interrupt import worker_pool
from torchrl_jepa.tasks.maze import layouts as maze

CHUNK = 10  # trajectories per worker task

_ENVS: dict[bytes, object] = {}  # per-process MazeEnv cache, one per layout


def _env(cells: np.ndarray, substeps: int):
    from torchrl_jepa.tasks.maze.env import MazeEnv

    key = cells.tobytes() + bytes([substeps])
    if key not in _ENVS:
        _ENVS[key] = MazeEnv(cells, episode_length=10**9, substeps=substeps)
    return _ENVS[key]


def random_velocities(rng: np.random.Generator, n: int, max_speed: float) -> np.ndarray:
    """``n`` vectors ``[n, 2]`` with uniform angle and norm ~ U[0, max_speed)."""
    angle = rng.uniform(0.0, 2 * np.pi, n)
    norm = rng.uniform(0.0, max_speed, n)
    return np.stack([np.cos(angle), np.sin(angle)], -1) * norm[:, None]


def _empty_arrays(n: int, length: int) -> dict[str, np.ndarray]:
    """Buffers for ``n`` trajectories of ``length`` actions (``length + 1`` frames)."""
    frames = length + 1
    return {
        "pixels": np.empty((n, frames, 3, 64, 64), np.uint8),
        "velocity": np.empty((n, frames, 2), np.float32),
        "position": np.empty((n, frames, 2), np.float32),
        "action": np.empty((n, length, 2), np.float32),
        "layout_id": np.empty(n, np.int64),
    }


def _trajectories(
    indices: list[int], layouts: list[np.ndarray], seed: int, length: int, substeps: int
) -> dict[str, np.ndarray]:
    """Simulate and render the trajectories ``indices`` (runs in a worker)."""
    from torchrl_jepa.tasks.maze.env import MAX_SPEED

    frames = length + 1
    out = _empty_arrays(len(indices), length)
    for j, i in enumerate(indices):
        rng = np.random.default_rng([seed, i])
        layout_id = i % len(layouts)
        cells = layouts[layout_id]
        env = _env(cells, substeps)
        open_cells = np.argwhere(cells)
        start = maze.sample_position_in_cell(open_cells[rng.integers(len(open_cells))], rng)
        env.set_state(start, random_velocities(rng, 1, MAX_SPEED)[0])
        actions = random_velocities(rng, length, MAX_SPEED)
        for t in range(frames):
            out["pixels"][j, t] = env.frame()
            out["velocity"][j, t] = env.velocity
            out["position"][j, t] = env.position
            if t < length:
                env.move(actions[t])
        out["action"][j] = actions
        out["layout_id"][j] = layout_id
    return out


def generate_maze_trajectories(
    num_trajectories: int = 1000,
    seed: int = 0,
    length: int = 100,
    num_layouts: int = 5,
    substeps: int = 4,
    workers: int = 2,
    progress: bool = True,
    layouts: list[np.ndarray] | None = None,
) -> tuple[TensorDict, dict]:
    """Generate the Maze offline dataset.

    Args:
        num_trajectories: number of trajectories, spread evenly over the layouts.
        seed: seed of every random draw (the layouts are :func:`maze.train_layouts`, fixed).
        length: actions per trajectory (frames = ``length + 1``; the paper's data: 100).
        num_layouts: number of training layouts.
        substeps: MuJoCo steps per action (as :class:`~torchrl_jepa.envs.MazeEnv`).
        workers: worker processes (0: in this process).
        progress: show a tqdm progress bar.
        layouts: the layouts ``bool [4, 4]`` to draw on (default: the ``num_layouts`` training
            layouts; the validation split passes its part of them).

    Returns:
        ``(data, stats)``: flat TensorDict ``[num_trajectories * (length + 1)]`` with ``pixels``
        uint8 [3, 64, 64], ``velocity`` [2], ``position`` [2], ``action`` [2] (target velocity;
        zeros on the last frame), ``layout_id`` (index into ``stats["layouts"]``), ``episode``,
        ``step`` and the ``next`` done flags, as the Wall datasets.
    """
    if num_trajectories < 1:
        raise ValueError(f"num_trajectories must be >= 1, got {num_trajectories}")
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    if workers < 0:
        raise ValueError(f"workers must be >= 0, got {workers}")
    layouts = maze.train_layouts(num_layouts) if layouts is None else list(layouts)
    chunks = [
        list(range(i, min(i + CHUNK, num_trajectories))) for i in range(0, num_trajectories, CHUNK)
    ]
    frames = length + 1
    arrays = _empty_arrays(num_trajectories, length)

    def store(idx: list[int], part: dict[str, np.ndarray]) -> None:
        for key, value in part.items():
            arrays[key][idx[0] : idx[-1] + 1] = value

    args = (layouts, seed, length, substeps)
    with tqdm(total=num_trajectories, desc="maze trajectories", disable=not progress) as bar:
        if workers == 0:
            for idx in chunks:
                store(idx, _trajectories(idx, *args))
                bar.update(len(idx))
        else:
            ctx = mp.get_context("spawn")  # no forked GL/MuJoCo state
            with worker_pool(workers, ctx) as pool:  # workers end with this process
                futures = {pool.submit(_trajectories, idx, *args): idx for idx in chunks}
                for future in cf.as_completed(futures):
                    store(futures[future], future.result())
                    bar.update(len(futures[future]))

    t = {k: torch.from_numpy(v) for k, v in arrays.items()}
    n = num_trajectories
    action = torch.cat([t["action"], torch.zeros(n, 1, 2)], dim=1)
    data = TensorDict(
        {
            "pixels": t["pixels"].reshape(n * frames, 3, 64, 64),
            "action": action.reshape(-1, 2),
            "position": t["position"].reshape(-1, 2),
            "velocity": t["velocity"].reshape(-1, 2),
            "layout_id": t["layout_id"][:, None].expand(n, frames).reshape(-1).contiguous(),
            **trajectory_fields(n, frames),
        },
        batch_size=[n * frames],
    )
    norms = np.linalg.norm(arrays["action"], axis=-1)
    cells_visited = maze.cell_of(arrays["position"].reshape(-1, 2))
    stats = {
        "num_trajectories": n,
        "frames_per_trajectory": frames,
        "num_frames": n * frames,
        "layouts": [c.astype(int).tolist() for c in layouts],
        "substeps": substeps,
        "action_norm_mean": float(norms.mean()),
        "action_norm_max": float(norms.max()),
        "speed_mean": float(np.linalg.norm(arrays["velocity"], axis=-1).mean()),
        "mean_displacement": float(
            np.linalg.norm(arrays["position"][:, -1] - arrays["position"][:, 0], axis=-1).mean()
        ),
        "mean_cells_per_trajectory": float(
            np.mean(
                [len({tuple(rc) for rc in traj}) for traj in cells_visited.reshape(n, frames, 2)]
            )
        ),
    }
    return data, stats
