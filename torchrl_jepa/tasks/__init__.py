"""Tasks: everything that differs between Wall WS, Wall WB and PointMaze, in one object each.

    task = get_task("wb", layout="fixed")
    data, meta = task.generate(num_trajectories=1000, seed=0)
    problems = task.evaluation_problems(episodes=200, seed=1_000_003)

Each task is one folder (``tasks/wall/``, ``tasks/maze/``: its simulator, envs, data collection,
:class:`Task` subclass, planning oracles and plots). Adding a task is one folder and one
:func:`register_task` call (below, or in the code that uses it); the recipe then runs it with
``task.name=<name>``, the table driver tables it and the ladder diagnoses it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torchrl_jepa.tasks.base import Problems, Rollouts, Task
from torchrl_jepa.tasks.maze import MAZE, MazeTask, maze_task
from torchrl_jepa.tasks.oracles import Oracles
from torchrl_jepa.tasks.wall import WALL_WB, WALL_WS, WallTask, wall_task

TASKS: dict[str, Callable[..., Task]] = {}


def register_task(name: str, factory: Callable[..., Task]) -> Callable[..., Task]:
    """Make ``factory(**options) -> Task`` the task ``name`` (``get_task``, ``task.name=``)."""
    if TASKS.get(name, factory) is not factory:
        raise ValueError(f"task name {name!r} is taken")
    TASKS[name] = factory
    return factory


register_task("ws", wall_task("ws", WALL_WS))  # the action bound and episode length: wall/sim.py
register_task("wb", wall_task("wb", WALL_WB))
register_task("maze", maze_task)


def get_task(name: str | Task, **options: Any) -> Task:
    """The task ``name`` of :data:`TASKS`, with ``options`` replacing its fields (e.g.
    ``layout="random"``, ``episode_length=24``); ``None`` options keep the defaults."""
    if isinstance(name, Task):
        return name.with_options(**{k: v for k, v in options.items() if v is not None})
    if name not in TASKS:
        raise ValueError(f"unknown task {name!r}; valid: {sorted(TASKS)}")
    return TASKS[name](**{k: v for k, v in options.items() if v is not None})


def task_from_config(cfg: Any) -> Task:
    """The task of a recipe's ``task`` config group (a mapping: ``name`` plus field overrides)."""
    options = {k: v for k, v in dict(cfg).items() if k != "name"}
    return get_task(cfg["name"], **options)


__all__ = [
    "MAZE",
    "TASKS",
    "WALL_WB",
    "WALL_WS",
    "MazeTask",
    "Oracles",
    "Problems",
    "Rollouts",
    "Task",
    "WallTask",
    "get_task",
    "maze_task",
    "register_task",
    "task_from_config",
    "wall_task",
]
