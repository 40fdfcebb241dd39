"""The task interface: everything that differs between goal-reaching tasks, in one object.

A :class:`Task` owns the observation layout (which frame keys the encoder reads, what a goal
observation looks like), the action bound, the episode and data lengths, dataset generation, the
fixed evaluation problems, the batched env that MPC runs on, the random-policy floor, the
ground-truth value quality (and how a run's summary reports it), its evaluation budget at the
recipe's scales, the planning ladder's oracles, its plots and the name of its planner preset.
Code above the tasks (recipes, the MPC loop, the table, the ladder) never branches on a task.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from torchrl_jepa.data.format import DatasetError, DatasetSettingsError
from torchrl_jepa.tasks.oracles import Oracles
from torchrl_jepa.validation import check_range, check_types

DeviceLike = torch.device | str

#: ``eval.episodes`` / ``eval.replan_every`` of a task that lists no budget for a scale.
DEFAULT_EVAL_BUDGET: dict[str, int] = {"episodes": 200, "replan_every": 1}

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
class Rollouts:
    """Action sequences run on the true dynamics from the starts of goal-reaching problems,
    to measure a learned predictor where the planner uses it
    (:func:`~torchrl_jepa.experiment.prediction_quality`).

    Attributes:
        frames: the encoder's inputs of every visited state, a TensorDict ``[n, K, T + 1]``
            (the start at ``T = 0``) of ``n`` problems, ``K`` candidate sequences each.
        actions: float ``[n, K, T, A]``, the executed actions.
        goals: the problems' goal observations, a TensorDict ``[n]`` of the same keys.
        step_kind: long ``[n, K, T]``, what each true step did, as indices into
            ``kind_names`` (e.g. the Wall's ``free`` / ``border`` / ``wall`` / ``door``); None
            where the task does not say.
        kind_names: the names of the step kinds.
    """

    frames: TensorDict
    actions: torch.Tensor
    goals: TensorDict
    step_kind: torch.Tensor | None = None
    kind_names: tuple[str, ...] = ()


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
    """

    name: str
    in_channels: int
    proprio_dim: int
    action_bound: float
    episode_length: int
    data_length: int
    planner_preset: str
    vcreg_over: str
    action_dim: int = 2
    distance_unit: ClassVar[str] = ""
    #: the frame key of the offline data that names a trajectory's layout (constant along it),
    #: None where the data has none; ``train.loss.value.random_goals=layout`` reads it
    layout_key: ClassVar[str | None] = None
    #: the image channel that holds the layout alone (the Wall's walls), None where no channel
    #: does; ``model.spatial_layout_grid`` reads it
    layout_channel: ClassVar[int | None] = None

    def __post_init__(self):
        check_types(self)
        for name in ("in_channels", "episode_length", "data_length", "action_dim"):
            check_range(name, getattr(self, name), 1)
        check_range("proprio_dim", self.proprio_dim, 0)
        check_range("action_bound", self.action_bound, 0, low_open=True)

    # ---- identity
    @property
    def mode(self) -> str:
        """A label of the task's variant (the Wall layout mode; ``""`` when there is none)."""
        return ""

    #: option fields that change the data and the env (the Wall's ``noise``, ``door_closed``):
    #: at a value other than their default they are part of :attr:`label` and of a dataset's meta
    identity_options: ClassVar[tuple[str, ...]] = ()

    @property
    def label(self) -> str:
        """``name`` plus the variant, e.g. ``wb-fixed``, and the :meth:`dataset_options`, e.g.
        ``wb-fixed-noise0.5-door_closed0.2`` (dataset caches and run directories)."""
        label = f"{self.name}-{self.mode}" if self.mode else self.name
        options = self.dataset_options().items()
        return label + "".join(
            f"-{k}{v:g}" if isinstance(v, float) else f"-{k}{v}" for k, v in options
        )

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

    def dataset_options(self) -> dict[str, Any]:
        """The options beyond the layout mode that make a dataset's identity (the Wall's noise),
        at their non-default values: :meth:`_meta` writes them, :meth:`check_meta` compares
        them (a meta without one holds the field's default), :attr:`label` names them."""
        return {
            f.name: getattr(self, f.name)
            for f in dataclasses.fields(self)
            if f.name in self.identity_options and getattr(self, f.name) != f.default
        }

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
            **self.dataset_options(),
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
            DatasetSettingsError: the task's, with other settings or :attr:`identity_options`
                (the message names each).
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
        for f in dataclasses.fields(self):  # a meta without an option: its default
            if f.name in self.identity_options:
                held[f.name], asked[f.name] = meta.get(f.name, f.default), getattr(self, f.name)
        differing = [
            f"{k} {held[k]} (want {v})" for k, v in asked.items() if v is not None and held[k] != v
        ]
        if differing:
            raise DatasetSettingsError(path, differing)

    # ---- evaluation
    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        raise NotImplementedError

    def make_env(
        self,
        problems: Problems,
        episode_length: int | None = None,
        device: DeviceLike = "cpu",
        seed: int | None = None,
    ) -> EnvBase:
        """A batched env with one episode per problem (:meth:`reset` starts them), simulated on
        ``device`` where the simulator is torch (Wall); MuJoCo (Maze) stays on the CPU. ``seed``:
        of the env's own randomness where its dynamics have some (None: unseeded)."""
        raise NotImplementedError

    def reset(self, env: EnvBase, problems: Problems) -> TensorDict:
        raise NotImplementedError

    def random_policy_success(
        self, episodes: int, seed: int, episode_length: int | None = None, policy_seed: int = 0
    ) -> float:
        """Success rate of uniformly random actions on the same problems (the floor)."""
        raise NotImplementedError

    #: the evaluation budget (``episodes``, ``replan_every``) at the recipe scales that take it
    #: from the task (``${task_eval:episodes}`` in ``recipes/config/scale/*.yaml``: paper, cpu),
    #: by scale name; see :meth:`evaluation_budget`
    eval_budgets: ClassVar[dict[str, dict[str, int]]] = {}

    def evaluation_budget(self, scale: str) -> dict[str, int]:
        """``{"episodes", "replan_every"}`` of the recipe's scale ``scale``: the task's entry for
        it in :attr:`eval_budgets`, else its ``"paper"`` entry, else :data:`DEFAULT_EVAL_BUDGET`
        (a new task runs at every scale without an entry)."""
        budgets = self.eval_budgets
        return {**DEFAULT_EVAL_BUDGET, **budgets.get(scale, budgets.get("paper", {}))}

    #: the headline key of :meth:`value_quality` (the table's per-cell number, the curves'; its
    #: label is the key capitalized), None for a task without ground-truth distances
    value_quality_metric: ClassVar[str | None] = None

    def value_quality(
        self,
        encode: Encode,
        distance: Distance,
        num_pairs: int,
        seed: int,
        *,
        gamma: float | None = None,
    ) -> dict:
        """Correlation of d(E(s), E(g)) with the true distance; ``{}`` without ground truth.
        ``gamma``: the discount of the run's value, for a reference that needs it (the Wall's
        expected value where a door may be closed); a task whose reference does not ignores it."""
        return {}

    def value_quality_summary(self, quality: dict) -> str:
        """The run summary's value-quality line (after ``value quality  ``) of a
        :meth:`value_quality` result (``{}``: none)."""
        if not quality:
            return "n/a (no ground-truth distances for this task)"
        return ", ".join(
            f"{k} {v:.3f}"
            for k, v in quality.items()
            if isinstance(v, float | int) and k != "num_pairs"
        )

    def planning_oracles(
        self,
        encode: Encode,
        distance: Distance,
        gamma: float,
        *,
        problems: Problems,
        action_norm: float,
        grid_step: float | None = None,
        bf16: bool = False,
    ) -> Oracles:
        """The planning ladder's truth for this task (``recipes/diagnose_planning.py``).

        Args:
            encode, distance: the run's trained encoder (eval mode) and planning distance, for
                row (c)'s table of the learned distance over true states.
            gamma: the discount of row (b)'s optimal value.
            problems: the run's evaluation problems (the table's error is measured on the first).
            action_norm: the dataset's mean action norm (the step length of the optimal value).
            grid_step: row (c)'s table spacing (None: the task's default).
            bf16: whether the encoder runs in bf16 (the task may allow its table more error).

        Raises:
            NotImplementedError: the task has no oracles (the ladder says so).
        """
        raise NotImplementedError(f"the ladder has no oracles for the {self.name} task")

    def prediction_rollouts(
        self,
        split: str,
        problems: int,
        candidates: int,
        horizon: int,
        seed: int,
        action_std: float | None = None,
    ) -> Rollouts:
        """``candidates`` action sequences of ``horizon`` steps from the starts of ``problems``
        goal-reaching problems on the ``split`` layouts (``"train"``: the data's, ``"eval"``: the
        evaluation's), run on the true dynamics. ``action_std`` None: actions drawn like the
        offline data's; a std (env units): independent Gaussian actions clipped to the bound,
        like a sampling planner's candidates.

        Raises:
            NotImplementedError: the task cannot simulate them (the measure says so).
        """
        raise NotImplementedError(f"the {self.name} task has no prediction rollouts")

    def wall_step_weights(self, window: TensorDictBase, weight: float) -> torch.Tensor:
        """Per-step weights ``float [B, T+1]`` of a data window ``[B, T+1]`` for L_pred
        (``train.loss.prediction.wall_weight``): ``weight`` for a step whose outcome the layout
        decides (the Wall: stopped by the middle wall, or through its door), 1 for the others
        and for the last frame (its action leads outside the window).

        Raises:
            NotImplementedError: the task does not label its steps.
        """
        raise NotImplementedError(
            f"the {self.name} task does not say which steps its layout decides"
        )

    def probe_targets(self) -> tuple[str, ...]:
        """Frame keys the latent probes regress on."""
        return ("position",)

    # ---- observations
    proprio_key: ClassVar[str | None] = None  # the frame key of the proprioception (None: none)
    streamable: ClassVar[bool] = False  # fast enough to generate data while training
    table_label: ClassVar[str] = (
        ""  # the task's column label in Table 2 (default: NAME upper-cased)
    )

    def encoder_inputs(self) -> tuple[str, ...]:
        """The frame keys the encoder reads, in its argument order."""
        return ("pixels", *((self.proprio_key,) if self.proprio_dim else ()))

    def encoder_args(self, td: TensorDict, key: str = "pixels") -> tuple[torch.Tensor, ...]:
        """The encoder's arguments for the observation ``td[key]`` (``"pixels"``, or a goal's
        frame key): the frame, and the proprioception where the task has one — a goal's is
        :meth:`goal_proprio` of the current one."""
        if not (self.proprio_dim and self.proprio_key in td.keys()):
            return (td[key],)
        proprio = td[self.proprio_key]
        return (td[key], proprio if key == "pixels" else self.goal_proprio(proprio))

    def goal_proprio(self, proprio: torch.Tensor) -> torch.Tensor:
        """The proprioception a goal observation carries (at rest: zeros)."""
        return torch.zeros_like(proprio)

    # ---- variants
    layout_modes: ClassVar[
        tuple[str, ...]
    ] = ()  # the task's layout modes (``task.layout``), if any

    def on_data_layouts(self) -> Task:
        """This task evaluated on the data's layouts: its evaluation problems, value quality and
        plots drawn from ``layouts("train")`` instead of the held-out ``layouts("eval")``. The
        ladder on both tells a generalisation gap from a model that fails where it was trained
        (``recipes/diagnose_planning.py --layouts data``)."""
        if not hasattr(self, "layouts"):
            raise NotImplementedError(f"the {self.name} task has no layout splits")
        cls = _on_data_layouts(type(self))
        return cls(**{f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.init})

    def with_layout(self, layout: str | None) -> Task:
        """This task in layout mode ``layout`` (None, or a task without layout modes: itself)."""
        return self if layout is None or not self.layout_modes else self.with_options(layout=layout)

    @property
    def column(self) -> str:
        """The task's label in tables (``WS``, ``WB``, ``Maze``)."""
        return self.table_label or self.name.upper()

    # ---- plots
    def plot_trajectories(self, result, path: str | os.PathLike, title: str = "") -> str:
        raise NotImplementedError

    def plot_value(self, encode: Encode, distance: Distance, path: str | os.PathLike) -> str | None:
        """A value-landscape figure, where the task has one (None otherwise)."""
        return None


@functools.cache
def _on_data_layouts(cls: type[Task]) -> type[Task]:
    """``cls`` whose ``layouts(split)`` is always the data's (:meth:`Task.on_data_layouts`)."""
    if getattr(cls, "on_data_layouts_of", None) is not None:
        return cls  # already evaluated on the data's layouts

    def layouts(self, split: str):
        return cls.layouts(self, "train")

    return type(
        f"{cls.__name__}OnDataLayouts",
        (cls,),
        {"layouts": layouts, "on_data_layouts_of": cls, "__doc__": cls.__doc__},
    )
