"""Tasks: everything that differs between Wall WS, Wall WB and PointMaze, in one object each.

    task = get_task("wb", layout="fixed")
    data, meta = task.generate(num_trajectories=1000, seed=0)
    problems = task.evaluation_problems(episodes=200, seed=1_000_003)

Adding a task is one module (a :class:`Task` subclass, its factory and its planner preset) and
one :func:`register_task` call; the recipe then runs it with ``task.name=<name>``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from torchrl_jepa.tasks.base import Problems, Task
from torchrl_jepa.tasks.maze import MAZE, MazeTask, maze_task
from torchrl_jepa.tasks.wall import WALL_WB, WALL_WS, WallTask, wall_task

TASKS: dict[str, Callable[..., Task]] = {}


def register_task(name: str, factory: Callable[..., Task]) -> Callable[..., Task]:
    """Make ``factory(**options) -> Task`` the task ``name`` (``get_task``, ``task.name=``)."""
    if TASKS.get(name, factory) is not factory:
        raise ValueError(f"task name {name!r} is taken")
    TASKS[name] = factory
    return factory


register_task("ws", wall_task("ws", WALL_WS))  # the action bound and episode length: envs/wall.py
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
    """The task of a recipe's ``task`` config group (``name`` plus field overrides)."""
    options = {k: v for k, v in dict(cfg).items() if k != "name"}
    return get_task(cfg["name"], **options)


def per_task(table: Any, task_name: str, key: str = "per_task") -> Any:
    """``table[task_name]`` (a scale's per-task budget), naming the task if it has no entry."""
    if task_name not in table:
        raise ValueError(
            f"{key} has no value for task {task_name!r} (it has {sorted(table)}): add one to the"
            " scale, or set the key on the command line"
        )
    return table[task_name]


def register_config_resolvers() -> None:
    """What composing the recipe's yaml needs: its defaults (``recipe_defaults``, from the
    dataclasses) and its resolvers: ``${task_attr:FIELD}`` reads a field of the run's task (so
    task defaults are written once, in the task), ``${per_task:{ws: 200, maze: 80}}`` picks a
    scale's budget for the run's task."""
    from omegaconf import OmegaConf

    import torchrl_jepa.experiment.schema  # noqa: F401 - registers recipe_defaults on import

    if not OmegaConf.has_resolver("task_attr"):
        OmegaConf.register_new_resolver(
            "task_attr", lambda field, _root_: getattr(task_from_config(_root_.task), field)
        )
    if not OmegaConf.has_resolver("per_task"):
        OmegaConf.register_new_resolver(
            "per_task", lambda table, _root_: per_task(table, _root_.task.name)
        )


__all__ = [
    "MAZE",
    "TASKS",
    "WALL_WB",
    "WALL_WS",
    "MazeTask",
    "Problems",
    "Task",
    "WallTask",
    "get_task",
    "maze_task",
    "per_task",
    "register_config_resolvers",
    "register_task",
    "task_from_config",
    "wall_task",
]
