"""The planners the recipe can build, by ``planner.name``.

A planner class is built as ``cls(env, preset, seed=seed, **overrides)`` (``env`` a
:class:`~torchrl_jepa.envs.latent.LatentGoalEnv`, ``preset`` an
:data:`~torchrl_jepa.planners.mppi.PRESETS` name, ``overrides`` the config's ``num_samples``,
``horizon``, ``iterations``) and used through TorchRL's ``MPCPlannerBase`` API. A second planner
plugs in with one call::

    register_planner("greedy", GreedyShooting)   # then: planner.name=greedy
"""

from __future__ import annotations

from torchrl.modules.planners import MPCPlannerBase

from torchrl_jepa.planners.mppi import CEMPlanner, MPPIPlanner

PLANNERS: dict[str, type[MPCPlannerBase]] = {}


def register_planner(name: str, cls: type[MPCPlannerBase]) -> type[MPCPlannerBase]:
    """Make ``cls`` buildable as ``planner.name=<name>``; returns ``cls``."""
    if not (isinstance(cls, type) and issubclass(cls, MPCPlannerBase)):
        raise TypeError(f"a planner must be a torchrl MPCPlannerBase subclass, got {cls!r}")
    if PLANNERS.get(name, cls) is not cls:
        raise ValueError(f"planner name {name!r} is taken by {PLANNERS[name].__name__}")
    PLANNERS[name] = cls
    return cls


def get_planner(name: str) -> type[MPCPlannerBase]:
    """The planner class registered as ``name``."""
    if name not in PLANNERS:
        raise ValueError(f"unknown planner {name!r}; registered: {sorted(PLANNERS)}")
    return PLANNERS[name]


register_planner("mppi", MPPIPlanner)
register_planner("cem", CEMPlanner)
