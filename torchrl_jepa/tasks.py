"""Tasks: everything that differs between Wall WS, Wall WB and PointMaze, in one object each.

A :class:`Task` owns the observation layout, the action bound, the episode and data lengths,
the layout mode (Wall), dataset generation, the fixed evaluation problems, the batched env that
MPC runs on, the random-policy floor, the ground-truth value quality (Wall), the trajectory plot
and the planner preset. Code above this module (recipes, the MPC loop) never branches on the
task's name::

    task = get_task("wb", layout="fixed")
    data, meta = task.generate(num_trajectories=1000, seed=0)
    problems = task.evaluation_problems(episodes=200, seed=1_000_003)

Adding a task is adding one :class:`Task` subclass and one :data:`TASKS` entry.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from torchrl_jepa.data.dataset import DatasetError, DatasetSettingsError
from torchrl_jepa.envs import maze, wall
from torchrl_jepa.envs.wall_env import WallBatchEnv, sample_tasks
from torchrl_jepa.metrics import wall_value_quality
from torchrl_jepa.validation import check_range, check_types

DeviceLike = torch.device | str

Encode = Callable[..., torch.Tensor]
Distance = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass(frozen=True)
class Problems:
    """Goal-reaching problems: ``layouts`` (Wall long [E, 2], Maze bool [E, 4, 4] open cells),
    ``start`` and ``goal`` float [E, 2]."""

    layouts: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor

    def __len__(self) -> int:
        return len(self.goal)

    def __getitem__(self, index: slice) -> Problems:
        return Problems(self.layouts[index], self.start[index], self.goal[index])


@dataclass(frozen=True)
class Task:
    """A goal-reaching task of the paper (base class; see :class:`WallTask`, :class:`MazeTask`).

    Attributes:
        name: registry name (``"ws"``, ``"wb"``, ``"maze"``).
        in_channels: image channels of an observation (``pixels uint8 [C, 64, 64]``).
        proprio_dim: size of the proprioceptive input of the encoder (0: none).
        action_bound: L2 bound of an action (Wall px per step, Maze target speed).
        episode_length: time limit of an evaluation episode.
        data_length: actions per offline trajectory.
        planner_preset: the :data:`~torchrl_jepa.planners.mppi.PRESETS` entry.
        vcreg_over: the dimensions VCReg's statistics run over (``batch`` or ``batch_time``).
        paper_eval_episodes, paper_replan_every: the paper's evaluation protocol.
        cpu_replan_every: replanning period of the ``scale=cpu`` budget.
    """

    name: str
    in_channels: int
    proprio_dim: int
    action_bound: float
    episode_length: int
    data_length: int
    planner_preset: str
    vcreg_over: str
    paper_eval_episodes: int
    paper_replan_every: int
    cpu_replan_every: int
    action_dim: int = 2
    distance_unit: ClassVar[str] = ""

    def __post_init__(self):
        check_types(self)
        for name in ("in_channels", "episode_length", "data_length", "action_dim"):
            check_range(name, getattr(self, name), 1)
        for name in ("paper_eval_episodes", "paper_replan_every", "cpu_replan_every"):
            check_range(name, getattr(self, name), 1)
        check_range("proprio_dim", self.proprio_dim, 0)
        check_range("action_bound", self.action_bound, 0, low_open=True)

    # ---- identity
    @property
    def mode(self) -> str:
        """A label of the task's variant (the Wall layout mode; ``""`` when there is none)."""
        return ""

    @property
    def label(self) -> str:
        """``name`` plus the variant, e.g. ``wb-fixed`` (dataset caches and run directories)."""
        return f"{self.name}-{self.mode}" if self.mode else self.name

    def with_options(self, **options: Any) -> Task:
        """A copy with some fields replaced (e.g. ``episode_length``); unknown names raise."""
        names = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(options) - names)
        if unknown:
            raise ValueError(
                f"task {self.name!r} has no option(s) {unknown}; valid: {sorted(names)}"
            )
        return dataclasses.replace(self, **options)

    # ---- data
    def dataset_name(self, num_trajectories: int, length: int, seed: int) -> str:
        return f"{self.label}-n{num_trajectories}-len{length}-seed{seed}"

    def generate(
        self,
        num_trajectories: int,
        seed: int,
        length: int | None = None,
        progress: bool = True,
        workers: int = 2,
    ) -> tuple[TensorDict, dict[str, Any]]:
        """Offline trajectories (a flat TensorDict) and their ``meta.json`` fields."""
        raise NotImplementedError

    def _meta(self, data, stats: dict, seed: int, generator: str, **fields: Any) -> dict:
        """The ``meta.json`` fields of a generated dataset."""
        return {
            **fields,
            "preset": self.name,
            "seed": seed,
            **stats,
            "action_max_norm": self.action_bound,
            "action_dim": self.action_dim,
            "pixel_shape": list(data["pixels"].shape[1:]),
            "generator": generator,
        }

    def describe_dataset(self, meta: dict[str, Any]) -> str:
        """Task-specific summary lines of a generated dataset's ``meta`` (the CLI prints them)."""
        return ""

    def dataset_bytes(self, num_trajectories: int, length: int) -> int:
        """About the bytes a generated dataset takes on disk (checked against free space before
        generating): ``uint8`` pixels plus a few float fields per frame."""
        return num_trajectories * (length + 1) * (self.in_channels * 64 * 64 + 64)

    def check_meta(
        self,
        meta: dict[str, Any],
        path: str | os.PathLike,
        num_trajectories: int | None = None,
        length: int | None = None,
        seed: int | None = None,
    ) -> None:
        """Check that a dataset's ``meta`` was generated for this task and, for each setting
        given, with it.

        Raises:
            DatasetError: another task or layout mode.
            DatasetSettingsError: the task's, with other settings (the message names each).
        """
        found = (meta.get("preset"), meta.get("layout_mode", ""))
        want = (self.name, self.mode)
        if found != want:
            raise DatasetError(
                f"dataset {path} is of task {found[0]!r} with layout mode {found[1] or None!r},"
                f" but the run asks for {want[0]!r} with {want[1] or None!r}; delete it or point"
                " data.root elsewhere to regenerate"
            )
        frames = meta.get("frames_per_trajectory")
        held = {
            "num_trajectories": meta.get("num_trajectories"),
            "length": None if frames is None else int(frames) - 1,
            "seed": meta.get("seed"),
        }
        asked = {"num_trajectories": num_trajectories, "length": length, "seed": seed}
        differing = [
            f"{k} {held[k]} (want {v})" for k, v in asked.items() if v is not None and held[k] != v
        ]
        if differing:
            raise DatasetSettingsError(path, differing)

    # ---- evaluation
    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        raise NotImplementedError

    def make_env(
        self, problems: Problems, episode_length: int | None = None, device: DeviceLike = "cpu"
    ) -> EnvBase:
        """A batched env with one episode per problem (:meth:`reset` starts them), simulated on
        ``device`` where the simulator is torch (Wall); MuJoCo (Maze) stays on the CPU."""
        raise NotImplementedError

    def reset(self, env: EnvBase, problems: Problems) -> TensorDict:
        raise NotImplementedError

    def random_policy_success(
        self, episodes: int, seed: int, episode_length: int | None = None, policy_seed: int = 0
    ) -> float:
        """Success rate of uniformly random actions on the same problems (the floor)."""
        raise NotImplementedError

    def value_quality(self, encode: Encode, distance: Distance, num_pairs: int, seed: int) -> dict:
        """Correlation of d(E(s), E(g)) with the true distance; ``{}`` without ground truth."""
        return {}

    def probe_targets(self) -> tuple[str, ...]:
        """Frame keys the latent probes regress on."""
        return ("position",)

    def encoder_inputs(self) -> tuple[str, ...]:
        return ("pixels", *(("velocity",) if self.proprio_dim else ()))

    # ---- plots
    def plot_trajectories(self, result, path: str | os.PathLike, title: str = "") -> str:
        raise NotImplementedError

    def plot_value(self, encode: Encode, distance: Distance, path: str | os.PathLike) -> str | None:
        """A value-landscape figure, where the task has one (None otherwise)."""
        return None


@dataclass(frozen=True)
class WallTask(Task):
    """Wall WS / WB: a 64 x 64 arena split by a wall with a door (see :mod:`~torchrl_jepa.envs.wall`).

    ``layout="fixed"`` uses PLDM's single layout everywhere; ``layout="random"`` gives every
    trajectory its own layout from the train layouts and evaluates on held-out layouts
    (:func:`~torchrl_jepa.envs.wall.layout_pool`).
    """

    layout: str = "fixed"
    distance_unit: ClassVar[str] = "px"

    def __post_init__(self):
        super().__post_init__()
        if self.layout not in wall.LAYOUT_MODES:
            raise ValueError(
                f"layout must be one of {list(wall.LAYOUT_MODES)}, got {self.layout!r}"
            )

    @property
    def mode(self) -> str:
        return self.layout

    @property
    def preset(self) -> wall.WallPreset:
        return wall.get_preset(self.name)

    def layouts(self, split: str) -> torch.Tensor:
        """``long [P, 2]``: the data (``"train"``) or evaluation (``"eval"``) layouts."""
        return wall.layout_pool(self.layout, split)

    def generate(self, num_trajectories, seed, length=None, progress=True, workers=2):
        from torchrl_jepa.data.collect import generate_wall_trajectories

        data, stats = generate_wall_trajectories(
            self.name,
            num_trajectories,
            seed,
            self.data_length if length is None else length,
            progress=progress,
            layouts=self.layouts("train"),
        )
        generator = "heading random walk, von Mises kappa=5, door-anchored crossing half"
        return data, self._meta(data, stats, seed, generator, task="wall", layout_mode=self.layout)

    def describe_dataset(self, meta):
        return (
            f"  crossing the wall {meta['crossing_count']} ({meta['crossing_fraction']:.1%})\n"
            f"  action norm       mean {meta['action_norm_mean']:.3f}, std"
            f" {meta['action_norm_std']:.3f}, max {meta['action_max_norm']}\n"
        )

    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        """Starts and goals in opposite rooms of the evaluation layouts, from ``seed``."""
        gen = torch.Generator().manual_seed(seed)
        return Problems(*sample_tasks(episodes, gen, self.layouts("eval")))

    def make_env(
        self, problems: Problems, episode_length: int | None = None, device: DeviceLike = "cpu"
    ) -> WallBatchEnv:
        steps = episode_length or self.episode_length
        return WallBatchEnv(len(problems), preset=self.name, episode_length=steps, device=device)

    def reset(self, env: WallBatchEnv, problems: Problems) -> TensorDict:
        return env.reset_to(problems.layouts, problems.start, problems.goal)

    @torch.no_grad()
    def random_policy_success(self, episodes, seed, episode_length=None, policy_seed=0):
        steps = episode_length or self.episode_length
        problems = self.evaluation_problems(episodes, seed)
        env = self.make_env(problems, steps)
        td = self.reset(env, problems)
        gen = torch.Generator().manual_seed(policy_seed)
        done = torch.zeros(episodes, dtype=torch.bool)
        for _ in range(steps):
            angle = torch.rand(episodes, generator=gen) * 2 * torch.pi
            norm = torch.rand(episodes, generator=gen) * self.action_bound
            action = torch.stack([norm * angle.cos(), norm * angle.sin()], -1)
            action = torch.where(done[:, None], torch.zeros_like(action), action)
            td = env.step(td.set("action", action))["next"]
            done |= td["is_success"].reshape(-1)
        return float(done.float().mean())

    def value_quality(self, encode, distance, num_pairs, seed):
        return wall_value_quality(encode, distance, num_pairs, seed, layouts=self.layouts("eval"))

    def probe_targets(self) -> tuple[str, ...]:
        return ("position", "layout") if self.layout == "random" else ("position",)

    def plot_trajectories(self, result, path, title=""):
        from torchrl_jepa.viz import plot_wall_trajectories

        return plot_wall_trajectories(
            result.positions, result.layouts, result.goals, result.success, path, title=title
        )

    def plot_value(self, encode, distance, path):
        from torchrl_jepa.viz import plot_value_landscape

        layout = self.layouts("eval")[0]
        goals = torch.tensor([[12.0, 12.0], [50.0, 50.0], [50.0, 20.0]])
        return plot_value_landscape(encode, distance, layout, goals, path, step=2.0)


@dataclass(frozen=True)
class MazeTask(Task):
    """PointMaze (gymnasium-robotics + MuJoCo): 5 training layouts, unseen evaluation layouts."""

    num_eval_layouts: int = 40
    distance_unit: ClassVar[str] = "cells"

    def __post_init__(self):
        super().__post_init__()
        check_range("num_eval_layouts", self.num_eval_layouts, 1)

    def generate(self, num_trajectories, seed, length=None, progress=True, workers=2):
        from torchrl_jepa.data.collect_maze import generate_maze_trajectories

        data, stats = generate_maze_trajectories(
            num_trajectories,
            seed,
            self.data_length if length is None else length,
            workers=workers,
            progress=progress,
        )
        generator = "i.i.d. target velocities, uniform angle, norm ~ U[0, 5), 5 train layouts"
        return data, self._meta(data, stats, seed, generator, task="maze")

    def describe_dataset(self, meta):
        return (
            f"  layouts           {len(meta['layouts'])}; cells visited per trajectory"
            f" {meta['mean_cells_per_trajectory']:.2f}\n"
            f"  action norm       mean {meta['action_norm_mean']:.3f}, max"
            f" {meta['action_norm_max']:.3f}; mean speed {meta['speed_mean']:.3f}\n"
        )

    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        """Episode ``i`` uses evaluation layout ``i mod num_eval_layouts`` (never a training
        layout) and a start/goal pair from ``default_rng([seed, i])`` (>= 3 cells apart)."""
        layouts = maze.eval_layouts(self.num_eval_layouts)
        cells, start, goal = [], [], []
        for i in range(episodes):
            c = layouts[i % self.num_eval_layouts]
            s, g = maze.sample_start_goal(c, np.random.default_rng([seed, i]))
            cells.append(torch.from_numpy(c))
            start.append(torch.from_numpy(s).float())
            goal.append(torch.from_numpy(g).float())
        return Problems(torch.stack(cells), torch.stack(start), torch.stack(goal))

    def make_env(
        self, problems: Problems, episode_length: int | None = None, device: DeviceLike = "cpu"
    ) -> EnvBase:
        from torchrl_jepa.envs.maze_env import MazeBatchEnv  # MuJoCo: on the CPU

        return MazeBatchEnv(
            list(problems.layouts.numpy()), episode_length=episode_length or self.episode_length
        )

    def reset(self, env, problems: Problems) -> TensorDict:
        return env.reset_to(problems.start, problems.goal)

    def random_policy_success(self, episodes, seed, episode_length=None, policy_seed=0):
        from torchrl_jepa.envs.maze_env import MazeEnv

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

    def plot_trajectories(self, result, path, title=""):
        from torchrl_jepa.viz import plot_maze_trajectories

        return plot_maze_trajectories(
            result.positions, result.layouts, result.goals, result.success, path, title=title
        )


def _wall(name: str, replan_every: int = 1) -> Callable[..., Task]:
    def make(**options: Any) -> Task:
        preset = wall.get_preset(name)
        task = WallTask(
            name=name,
            in_channels=2,
            proprio_dim=0,
            action_bound=preset.max_norm,
            episode_length=preset.episode_length,
            data_length=64,
            planner_preset=f"wall_{name}",
            vcreg_over="batch",
            paper_eval_episodes=200,
            paper_replan_every=replan_every,
            cpu_replan_every=2,
        )
        return task.with_options(**options)

    return make


def _maze(**options: Any) -> Task:
    from torchrl_jepa.envs.maze_env import EPISODE_LENGTH, MAX_SPEED

    task = MazeTask(
        name="maze",
        in_channels=3,
        proprio_dim=2,
        action_bound=MAX_SPEED,
        episode_length=EPISODE_LENGTH,
        data_length=100,
        planner_preset="maze",
        vcreg_over="batch_time",
        paper_eval_episodes=80,
        paper_replan_every=4,
        cpu_replan_every=4,
    )
    return task.with_options(**options)


TASKS: dict[str, Callable[..., Task]] = {
    "ws": _wall("ws"),  # the action bound and episode length are the preset's (envs/wall.py)
    "wb": _wall("wb"),
    "maze": _maze,
}


def get_task(name: str | Task, **options: Any) -> Task:
    """The task ``name`` of :data:`TASKS`, with ``options`` replacing its fields (e.g.
    ``layout="random"``, ``episode_length=24``); ``None`` options keep the defaults."""
    if isinstance(name, Task):
        return name.with_options(**{k: v for k, v in options.items() if v is not None})
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid: {sorted(TASKS)}")
    return TASKS[name](**{k: v for k, v in options.items() if v is not None})


def task_from_config(cfg: Any) -> Task:
    """The task of a recipe's ``task`` config group (``name`` plus field overrides)."""
    options = {k: v for k, v in dict(cfg).items() if k != "name"}
    return get_task(cfg["name"], **options)


def register_config_resolvers() -> None:
    """``${task_attr:FIELD}`` in the recipe's yaml reads a field of the run's task (so task
    defaults are written once, here, and the yaml refers to them)."""
    from omegaconf import OmegaConf

    if not OmegaConf.has_resolver("task_attr"):
        OmegaConf.register_new_resolver(
            "task_attr", lambda field, _root_: getattr(task_from_config(_root_.task), field)
        )
