"""The recipe yaml's hydra wiring to the tasks: its defaults (``recipe_defaults``) and its
resolvers. The tasks themselves know nothing of hydra or omegaconf."""

from __future__ import annotations

from torchrl_jepa.tasks import task_from_config


def register_config_resolvers() -> None:
    """What composing the recipe's yaml needs: its defaults (``recipe_defaults``, from the
    dataclasses) and its resolvers: ``${task_attr:FIELD}`` reads a field of the run's task (so
    task defaults are written once, in the task), ``${task_eval:episodes}`` /
    ``${task_eval:replan_every}`` the run's task's evaluation budget at the run's scale
    (:meth:`~torchrl_jepa.tasks.Task.evaluation_budget` of ``scale_name``)."""
    from omegaconf import OmegaConf

    import torchrl_jepa.experiment.schema  # noqa: F401 - registers recipe_defaults on import

    if not OmegaConf.has_resolver("task_attr"):
        OmegaConf.register_new_resolver(
            "task_attr", lambda field, _root_: getattr(task_from_config(_root_.task), field)
        )
    if not OmegaConf.has_resolver("task_eval"):
        OmegaConf.register_new_resolver(
            "task_eval",
            lambda key, _root_: task_from_config(_root_.task).evaluation_budget(_root_.scale_name)[
                key
            ],
        )


def register_task_config(name: str, **options) -> None:
    """Make ``task=<name>`` an option of the recipe's ``task`` group for a task registered
    outside ``recipes/config/task/`` (another package's, a test's): its config is ``name`` and
    ``options`` (the task's fields the yaml would set; the others keep the task's defaults).
    The paper's tasks have their yaml there, with their options documented."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(group="task", name=name, node={"name": name, **options})
