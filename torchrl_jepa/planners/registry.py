"""The planners the recipe can build, by ``planner.name``: one :class:`PlannerSpec` each.

A planner is a TorchRL ``MPCPlannerBase`` subclass built as ``cls(env, settings, seed=seed)``
(``env`` a :class:`~torchrl_jepa.envs.latent.LatentGoalEnv`, ``settings`` an instance of the
spec's settings dataclass, e.g. :class:`~torchrl_jepa.planners.config.MPPIConfig`). The recipe's
``planner.<name>`` block holds one key per settings field (null: the task's default,
:func:`~torchrl_jepa.planners.config.planner_defaults`); ``planner.num_samples``,
``planner.horizon`` and ``planner.iterations`` are the budget every planner shares. A second
planner plugs in with one call::

    register_planner("greedy", GreedyShooting, GreedyConfig)   # then: planner.name=greedy
                                                               # planner.greedy.<field>=...
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

from torchrl.modules.planners import MPCPlannerBase

from torchrl_jepa.planners.config import CEMConfig, MPPIConfig
from torchrl_jepa.planners.mppi import CEMPlanner, MPPIPlanner

#: the settings every planner shares: the recipe's ``planner.*`` budget keys
BUDGET_FIELDS = ("num_samples", "horizon", "iterations")


@dataclass(frozen=True)
class PlannerSpec:
    """A planner: its name, class and settings dataclass (its ``planner.<name>`` block: the
    settings fields except :data:`BUDGET_FIELDS` and ``name``)."""

    name: str
    cls: type[MPCPlannerBase]
    settings: type = MPPIConfig

    @property
    def option_fields(self) -> tuple[str, ...]:
        """The keys of the planner's ``planner.<name>`` block."""
        return tuple(
            f.name
            for f in dataclasses.fields(self.settings)
            if f.name not in BUDGET_FIELDS and f.name != "name"
        )

    def make_settings(self, defaults: Any, **changes: Any) -> Any:
        """``settings`` from ``defaults`` (the task's planner defaults, e.g. an MPPIConfig
        preset: the fields both have) with ``changes`` (the run's non-null keys)."""
        fields = {f.name for f in dataclasses.fields(self.settings)}
        base = {
            f.name: getattr(defaults, f.name)
            for f in dataclasses.fields(defaults)
            if f.name in fields
        }
        # one noise setting replaces the other (a preset gives one of the two)
        if "noise_std" in changes and "noise_sigma" not in changes and "noise_sigma" in base:
            base["noise_sigma"] = None
        if "noise_sigma" in changes and "noise_std" not in changes and "noise_std" in base:
            base["noise_std"] = None
        return self.settings(**{**base, **changes})

    def build(self, env, settings: Any, seed: int | None = None) -> MPCPlannerBase:
        return self.cls(env, settings, seed=seed)


PLANNERS: dict[str, PlannerSpec] = {}


def register_planner(
    name: str, cls: type[MPCPlannerBase], settings: type = MPPIConfig
) -> type[MPCPlannerBase]:
    """Make ``cls`` (configured by the dataclass ``settings``) buildable as
    ``planner.name=<name>``; returns ``cls``."""
    if not (isinstance(cls, type) and issubclass(cls, MPCPlannerBase)):
        raise TypeError(f"a planner must be a torchrl MPCPlannerBase subclass, got {cls!r}")
    if not (isinstance(settings, type) and dataclasses.is_dataclass(settings)):
        raise TypeError(f"a planner's settings must be a dataclass, got {settings!r}")
    spec = PlannerSpec(name, cls, settings)
    if PLANNERS.get(name, spec) != spec:
        raise ValueError(f"planner name {name!r} is taken by {PLANNERS[name].cls.__name__}")
    PLANNERS[name] = spec
    return cls


def get_planner(name: str) -> PlannerSpec:
    """The planner registered as ``name``."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; registered: {sorted(PLANNERS)}")
    return PLANNERS[name]


register_planner("mppi", MPPIPlanner, MPPIConfig)
register_planner("cem", CEMPlanner, CEMConfig)
