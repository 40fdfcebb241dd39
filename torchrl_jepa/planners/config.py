"""MPPI settings and their named presets (the tasks register theirs).

Noise: PLDM (and so the paper's "standard deviation 12" and "5") sets ``Σ = noise_sigma · I``, i.e.
``noise_sigma`` is a **variance** in PLDM's *normalised* action units. :class:`MPPIConfig` keeps the
paper's number as ``noise_sigma`` and converts it to a std in env units with ``action_scale``
(the env-unit size of one normalised action unit)::

    std = sqrt(noise_sigma) * action_scale          (unless noise_std, in env units, is given)

Wall: PLDM z-scores actions, per-axis action std ≈ 0.75 px for WS (norms ~ N(1, 0.4)) and ≈ 1.5 px
for WB (norms ~ N(2, 0.8)), so ``std = sqrt(12) * 0.75 ≈ 2.6 px`` (WS, bound 1.8 px) and
``sqrt(12) * 1.5 ≈ 5.2 px`` (WB, bound 3.6 px). Maze: raw units (PLDM's maze normaliser is the
identity), ``std = sqrt(5) ≈ 2.24`` against an action bound of 1.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

__all__ = [
    "COST_MODES",
    "PAD_MODES",
    "PRESETS",
    "CEMConfig",
    "MPPIConfig",
    "get_config",
    "planner_defaults",
    "register_preset",
]

COST_MODES = ("sum", "terminal", "discounted")
PAD_MODES = ("zero", "last")


@dataclass(frozen=True)
class MPPIConfig:
    """MPPI settings. Sizes in samples/steps; stds in the env's action units.

    Attributes:
        num_samples: K candidate sequences per problem and iteration.
        horizon: default planning horizon H (``plan(horizon=...)`` overrides it per call).
        temperature: λ > 0 of ``softmax(-(c - min c) / λ)``; smaller is greedier.
        iterations: I MPPI iterations per replan (PLDM and the paper: 1).
        noise_sigma: PLDM's ``noise_sigma``, the noise **variance** in normalised action units
            (the paper's "standard deviation 12" / "5"). Converted with ``action_scale``.
        noise_std: the noise std directly in env units (exclusive with ``noise_sigma``).
        noise_beta: β ≥ 0 of the noise's power spectrum ``∝ 1 / f^β`` along the horizon
            (iCEM's coloured noise): 0 is white noise (classic MPPI), 1 pink, 2 red (Brownian-like:
            smooth candidates whose direction drifts, like the data's walks). Every step keeps
            the std; only the correlation between steps changes.
        action_scale: env units per normalised action unit (used with ``noise_sigma``, or as the
            std when neither noise field is set).
        min_std, max_std: clamp of the std after each iteration (and of the initial std);
            ``max_std=None`` means the initial std.
        top_k: weight only the ``top_k`` lowest-cost candidates (``None``: all, classic MPPI).
        cost: ``"sum"`` (Σ_t d(z_t, g), PLDM/paper), ``"terminal"`` (d(z_H, g)) or
            ``"discounted"`` (Σ_t discount^t d(z_t, g)).
        discount: factor of ``"discounted"`` costs, in (0, 1].
        control_cost: add the MPPI perturbation cost ``λ Σ_t U_t·ε_t / s_t²`` (PLDM's
            ``pytorch_mppi`` has it; off by default).
        pad: how the shifted warm-start plan is padded: ``"zero"`` or ``"last"`` (repeat the
            last kept action).
        chunk_size: rows (problems × samples) imagined per chunk; ``None``: the env's
            (:func:`~torchrl_jepa.envs.latent.default_chunk_size` of its device: 4096 on a CPU,
            where 2000-4000 is best, 131072 on CUDA). Plans do not depend on it.
        name: preset name.

    The episode length and the replanning period belong to the task and the MPC loop
    (:class:`~torchrl_jepa.tasks.Task`, :func:`~torchrl_jepa.planners.mpc.evaluate`), not here.
    """

    num_samples: int = 200
    horizon: int = 32
    temperature: float = 0.005
    iterations: int = 1
    noise_sigma: float | None = None
    noise_std: float | None = None
    noise_beta: float = 0.0
    action_scale: float = 1.0
    min_std: float = 0.05
    max_std: float | None = None
    top_k: int | None = None
    cost: str = "sum"
    discount: float = 1.0
    control_cost: bool = False
    pad: str = "zero"
    chunk_size: int | None = None
    name: str = "custom"

    def __post_init__(self) -> None:
        def positive_int(name: str) -> None:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be a positive int, got {v!r}")

        for name in ("num_samples", "horizon", "iterations"):
            positive_int(name)
        if self.chunk_size is not None:
            positive_int("chunk_size")
        if not (isinstance(self.temperature, (int, float)) and self.temperature > 0):
            raise ValueError(f"temperature must be > 0, got {self.temperature!r}")
        if self.noise_sigma is not None and self.noise_std is not None:
            raise ValueError("give noise_sigma (PLDM variance) or noise_std, not both")
        if self.noise_sigma is not None and not self.noise_sigma > 0:
            raise ValueError(f"noise_sigma (a variance) must be > 0, got {self.noise_sigma}")
        if self.noise_std is not None and not self.noise_std > 0:
            raise ValueError(f"noise_std must be > 0, got {self.noise_std}")
        if not (isinstance(self.noise_beta, (int, float)) and 0 <= self.noise_beta <= 4):
            raise ValueError(
                f"noise_beta must be in [0, 4] (0: white noise), got {self.noise_beta!r}"
            )
        if not self.action_scale > 0:
            raise ValueError(f"action_scale must be > 0, got {self.action_scale}")
        if not self.min_std >= 0:
            raise ValueError(f"min_std must be >= 0, got {self.min_std}")
        if self.max_std is not None and not self.max_std >= self.min_std:
            raise ValueError(f"max_std ({self.max_std}) must be >= min_std ({self.min_std})")
        if self.top_k is not None:
            positive_int("top_k")
            if self.top_k > self.num_samples:
                raise ValueError(
                    f"top_k ({self.top_k}) must be <= num_samples ({self.num_samples})"
                )
        if self.cost not in COST_MODES:
            raise ValueError(f"cost must be one of {COST_MODES}, got {self.cost!r}")
        if not 0 < self.discount <= 1:
            raise ValueError(f"discount must be in (0, 1], got {self.discount}")
        if self.pad not in PAD_MODES:
            raise ValueError(f"pad must be one of {PAD_MODES}, got {self.pad!r}")

    @property
    def init_std(self) -> float:
        """Initial noise std in env units (before the ``[min_std, max_std]`` clamp)."""
        if self.noise_std is not None:
            return float(self.noise_std)
        if self.noise_sigma is not None:
            return math.sqrt(self.noise_sigma) * self.action_scale
        return float(self.action_scale)

    @property
    def std_bounds(self) -> tuple[float, float]:
        """``(min_std, max_std)`` with ``max_std=None`` resolved to the initial std."""
        hi = self.init_std if self.max_std is None else float(self.max_std)
        return float(self.min_std), max(hi, float(self.min_std))

    def replace(self, **changes) -> MPPIConfig:
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class CEMConfig(MPPIConfig):
    """:class:`MPPIConfig` plus CEM's ``num_elites``: samples kept per iteration (None: 10 % of
    ``num_samples``, at least 1). ``temperature``, ``top_k`` and ``control_cost`` are unused."""

    num_elites: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        n, k = self.num_elites, self.num_samples
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= k):
            raise ValueError(f"num_elites must be an int in [1, num_samples = {k}], got {n!r}")


#: The named presets (``planner.preset``), registered by the tasks that own them
#: (:mod:`torchrl_jepa.tasks.wall`: ``wall_ws``, ``wall_wb``; :mod:`torchrl_jepa.tasks.maze`: ``maze``).
PRESETS: dict[str, MPPIConfig] = {}


def register_preset(config: MPPIConfig) -> MPPIConfig:
    """Make ``config`` the preset ``config.name``; returns it."""
    if PRESETS.get(config.name, config) != config:
        raise ValueError(f"MPPI preset name {config.name!r} is taken")
    PRESETS[config.name] = config
    return config


def get_config(config: MPPIConfig | str | None = None, **overrides) -> MPPIConfig:
    """An :class:`MPPIConfig` from a preset name, a config or the defaults, with overrides."""
    if config is None:
        config = MPPIConfig()
    elif isinstance(config, str):
        if config not in PRESETS:
            raise ValueError(f"unknown MPPI preset {config!r}; valid presets: {sorted(PRESETS)}")
        config = PRESETS[config]
    elif not isinstance(config, MPPIConfig):
        raise TypeError(f"config must be an MPPIConfig, a preset name or None, got {config!r}")
    return config.replace(**overrides) if overrides else config


def planner_defaults(task) -> MPPIConfig:
    """The planner settings ``task`` is planned with by default: its preset
    (``task.planner_preset``, registered with :func:`register_preset` by the task's module), the
    one source of a task's planner defaults."""
    return get_config(task.planner_preset)
