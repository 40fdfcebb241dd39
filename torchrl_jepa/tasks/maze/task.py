"""PointMaze (gymnasium-robotics + MuJoCo, the paper's Maze): 5 training layouts, unseen
evaluation layouts, target-velocity control with the velocity as proprioception; its MPPI preset."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from torchrl_jepa.planners.config import MPPIConfig, register_preset
from torchrl_jepa.tasks.base import DeviceLike, Problems, Task
from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.oracles import Oracles
from torchrl_jepa.validation import FieldError, check_range

#: Paper, Maze: 500 samples, noise 5 (PLDM variance, raw units), λ 0.0025, horizon 100.
MAZE = register_preset(
    MPPIConfig(
        name="maze",
        num_samples=500,
        horizon=100,
        temperature=0.0025,
        noise_sigma=5.0,
        action_scale=1.0,
    )
)


@dataclass(frozen=True)
class MazeTask(Task):
    """PointMaze (gymnasium-robotics + MuJoCo): 5 training layouts, unseen evaluation layouts.

    ``split="validation"`` is the model-selection protocol: the data of 4 of the training layouts,
    evaluation on the fifth (:func:`~torchrl_jepa.tasks.maze.layouts.split_layouts`); the held-out
    evaluation layouts are in neither."""

    num_eval_layouts: int = 40
    split: str = "test"
    distance_unit: ClassVar[str] = "cells"
    layout_key: ClassVar[str | None] = "layout_id"
    proprio_key: ClassVar[str | None] = "velocity"
    table_label: ClassVar[str] = "Maze"
    #: the paper's protocol: 80 problems, 4 actions executed per plan
    eval_budgets: ClassVar[dict[str, dict[str, int]]] = {
        "paper": {"episodes": 80, "replan_every": 4},
        "cpu": {"episodes": 80, "replan_every": 4},
    }

    def __post_init__(self):
        super().__post_init__()
        check_range("num_eval_layouts", self.num_eval_layouts, 1)
        if self.split not in maze.SPLITS:
            raise FieldError(
                "split", f"split must be one of {list(maze.SPLITS)}, got {self.split!r}"
            )

    @property
    def mode(self) -> str:
        return "validation" if self.split == "validation" else ""

    def layouts(self, part: str) -> list[np.ndarray]:
        """The data (``"train"``) or evaluation (``"eval"``) layouts of the task's split."""
        return maze.split_layouts(self.split, part, self.num_eval_layouts)

    def generate(self, num_trajectories, seed, length=None, progress=True, workers=2):
        from torchrl_jepa.tasks.maze.collect import generate_maze_trajectories

        data, stats = generate_maze_trajectories(
            num_trajectories,
            seed,
            self.data_length if length is None else length,
            workers=workers,
            progress=progress,
            layouts=self.layouts("train"),
        )
        n = len(stats["layouts"])
        generator = f"i.i.d. target velocities, uniform angle, norm ~ U[0, 5), {n} train layouts"
        extra = {"layout_mode": self.mode} if self.mode else {}
        return data, self._meta(data, stats, seed, generator, task="maze", **extra)

    def describe_dataset(self, meta):
        return (
            f"  layouts           {len(meta['layouts'])}; cells visited per trajectory"
            f" {meta['mean_cells_per_trajectory']:.2f}\n"
            f"  action norm       mean {meta['action_norm_mean']:.3f}, max"
            f" {meta['action_norm_max']:.3f}; mean speed {meta['speed_mean']:.3f}\n"
        )

    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        """Episode ``i`` uses evaluation layout ``i mod len(layouts)`` (never a layout of the
        data) and a start/goal pair from ``default_rng([seed, i])`` (>= 3 cells apart)."""
        layouts = self.layouts("eval")
        cells, start, goal = [], [], []
        for i in range(episodes):
            c = layouts[i % len(layouts)]
            s, g = maze.sample_start_goal(c, np.random.default_rng([seed, i]))
            cells.append(torch.from_numpy(c))
            start.append(torch.from_numpy(s).float())
            goal.append(torch.from_numpy(g).float())
        return Problems(torch.stack(cells), torch.stack(start), torch.stack(goal))

    def make_env(
        self,
        problems: Problems,
        episode_length: int | None = None,
        device: DeviceLike = "cpu",
        seed: int | None = None,  # unused: the Maze's dynamics are deterministic
    ) -> EnvBase:
        from torchrl_jepa.tasks.maze.env import MazeBatchEnv  # MuJoCo: on the CPU

        return MazeBatchEnv(
            list(problems.layouts.numpy()), episode_length=episode_length or self.episode_length
        )

    def reset(self, env, problems: Problems) -> TensorDict:
        return env.reset_to(problems.start, problems.goal)

    def random_policy_success(self, episodes, seed, episode_length=None, policy_seed=0):
        from torchrl_jepa.tasks.maze.env import MazeEnv

        steps = episode_length or self.episode_length
        problems = self.evaluation_problems(episodes, seed)
        rng = np.random.default_rng(policy_seed)
        envs: dict[bytes, MazeEnv] = {}
        successes = 0
        for i in range(episodes):
            c = problems.layouts[i].numpy()
            if c.tobytes() not in envs:
                envs[c.tobytes()] = MazeEnv(c, steps)
            env = envs[c.tobytes()]
            env.set_state(problems.start[i].numpy())
            g = problems.goal[i].numpy()
            for _ in range(steps):  # physics only: the policy needs no frames
                angle, norm = rng.uniform(0, 2 * np.pi), rng.uniform(0, self.action_bound)
                env.move(norm * np.array([np.cos(angle), np.sin(angle)]))
                if np.linalg.norm(env.position - g) < env.success_threshold:
                    successes += 1
                    break
        for env in envs.values():
            env.close()
        return successes / episodes

    def planning_oracles(
        self, encode, distance, gamma, *, problems, action_norm, grid_step=None, bf16=False
    ):
        """The ball's exact free-space step with walls as sliding contacts (MuJoCo's contacts to
        first order), the path through the doorways' midpoints, the mean free-space step as the
        step length, and a table of the learned latents over a position grid (0.1 units; for an
        encoder not affine in the velocity, the spatial one, a grid of 0.25 units x a velocity
        grid of 1.25)."""
        from torchrl_jepa.tasks.maze import oracles
        from torchrl_jepa.tasks.maze.env import MazeEnv

        env = MazeEnv(maze.train_layouts()[0])
        alpha, beta = env.free_space_step()
        env.close()
        rtol = oracles.BF16_AFFINE_RTOL if bf16 else oracles.FP32_AFFINE_RTOL
        table = oracles.LearnedMazeDistanceTable(
            encode, distance, grid_step=grid_step or 0.1, affine_rtol=rtol, velocity_step=1.25
        )
        return Oracles(
            oracles.read_maze_state,
            oracles.TrueMazeDynamics(self.action_bound, alpha, beta),
            oracles.STATE_DIM,
            oracles.MazeGeodesicCost(),
            # steady speed |a|: a step moves (alpha + beta) |a|
            oracles.MazeDiscountedValueCost(gamma, (alpha + beta) * action_norm),
            table,
            table.interpolation_error(problems.layouts[0], problems.goal[0]),
            "cell units",
        )

    def plot_trajectories(self, result, path, title=""):
        from torchrl_jepa.tasks.maze.plots import plot_maze_trajectories

        return plot_maze_trajectories(
            result.positions, result.layouts, result.goals, result.success, path, title=title
        )


def maze_task(**options: Any) -> Task:
    """The PointMaze task, with ``options`` replacing its fields."""
    task = MazeTask(
        name="maze",
        in_channels=3,
        proprio_dim=2,
        action_bound=maze.MAX_SPEED,
        episode_length=maze.EPISODE_LENGTH,
        data_length=100,
        planner_preset=MAZE.name,
        vcreg_over="batch_time",
    )
    return task.with_options(**options)
