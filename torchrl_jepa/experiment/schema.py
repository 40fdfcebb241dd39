"""The recipe config's defaults, written once: the dataclasses of its groups.

:func:`recipe_defaults` reads every field default of ``data``, ``model``, ``train``, ``planner``
and ``eval`` from their dataclasses, and the module registers them with hydra's ``ConfigStore``
as ``recipe_defaults``, the first entry of ``recipes/config/offline_vf_jepa.yaml``'s defaults
list. The yaml keeps only the recipe's choices over them (the task's defaults through
``${task_attr:...}``, ``bf16: auto``), the run switches and the comments; the scales and the
command line override as usual. ``tests/recipes/test_config_groups.py`` checks that a composed
config's values are the dataclasses' wherever the yaml makes no choice.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from torchrl_jepa.experiment.config import DataConfig, EvalConfig, ModelConfig, PlannerConfig
from torchrl_jepa.training import TrainConfig

SCHEMA_NAME = "recipe_defaults"
GROUP_CLASSES: dict[str, type] = {
    "data": DataConfig,
    "model": ModelConfig,
    "train": TrainConfig,
    "planner": PlannerConfig,
    "eval": EvalConfig,
}


def _default(field: dataclasses.Field) -> Any:
    value = field.default_factory() if field.default is dataclasses.MISSING else field.default
    return list(value) if isinstance(value, tuple) else value  # yaml has lists, not tuples


def _defaults(cls: type) -> dict[str, Any]:
    """``{key: default}`` of a dataclass, nested blocks as nested dicts."""
    out = {}
    for f in dataclasses.fields(cls):
        value = _default(f)
        if dataclasses.is_dataclass(value):
            value = _defaults(type(value))
        elif isinstance(value, dict) and all(dataclasses.is_dataclass(v) for v in value.values()):
            value = {k: _defaults(type(v)) for k, v in value.items()}  # train.loss: its blocks
        out[f.name] = value
    return out


def recipe_defaults() -> dict[str, dict[str, Any]]:
    """``{group: {key: default}}`` of every dataclass-backed group; ``planner`` with one block
    ``planner.<name>`` of each registered planner's settings (null: the task's)."""
    from torchrl_jepa.planners.registry import PLANNERS

    groups = {group: _defaults(cls) for group, cls in GROUP_CLASSES.items()}
    planner = {k: v for k, v in groups["planner"].items() if k != "options"}
    planner.update({name: dict.fromkeys(spec.option_fields) for name, spec in PLANNERS.items()})
    groups["planner"] = planner
    return groups


def register_schema() -> None:
    """Store :func:`recipe_defaults` in hydra's ``ConfigStore`` (done on import)."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name=SCHEMA_NAME, node=recipe_defaults())


register_schema()
