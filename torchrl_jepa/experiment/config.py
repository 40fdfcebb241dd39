"""The recipe's config groups as dataclasses, validated together before any work.

Each yaml group of ``recipes/config/offline_vf_jepa.yaml`` maps 1:1 onto one dataclass here
(``train`` onto :class:`~torchrl_jepa.training.TrainConfig`, ``task`` onto the
:class:`~torchrl_jepa.tasks.Task` registry); :func:`load_config` builds them all and raises one
``ValueError`` that names the full key (``planner.num_samples must be >= 1, got 0``).
"""

from __future__ import annotations

import dataclasses
import difflib
from dataclasses import dataclass
from typing import Any

import torch

from torchrl_jepa.approaches import Approach, get_approach
from torchrl_jepa.data.stream import stream_trajectories
from torchrl_jepa.device import resolve_bf16, resolve_device
from torchrl_jepa.models.encoders import ENCODER_SIZES
from torchrl_jepa.models.spatial import SPATIAL_MAP_SIZES
from torchrl_jepa.objectives.registry import ENCODER_LOSSES
from torchrl_jepa.planners.config import PRESETS as PLANNER_PRESETS
from torchrl_jepa.planners.config import get_config as get_planner_config
from torchrl_jepa.planners.config import planner_defaults
from torchrl_jepa.planners.registry import BUDGET_FIELDS, PLANNERS, get_planner
from torchrl_jepa.tasks import Task, task_from_config
from torchrl_jepa.training import TrainConfig
from torchrl_jepa.training.phases import predictor_updates
from torchrl_jepa.validation import MAX_SEED, FieldError, check_range, check_types

#: ``data.source``: the cached dataset on disk, or trajectories generated while training
DATA_SOURCES = ("disk", "stream")


@dataclass(frozen=True)
class DataConfig:
    """``data``: the offline dataset (cached under ``root``, generated when missing).

    ``source="stream"`` (Wall tasks) reads no dataset: trajectories are generated in memory
    while training (:class:`~torchrl_jepa.data.TrajectoryStream`), ``stream_capacity`` held at
    a time, ``stream_refresh`` of them replaced by new ones every ``stream_refresh_every``
    training steps (0: never), each chunk seeded by ``(seed, chunk)``; ``num_trajectories`` is
    then unused.
    """

    root: str = "datasets"
    seed: int = 0
    num_trajectories: int = 1000
    length: int | None = None  # actions per trajectory (None: the task's)
    workers: int = 2  # Maze rendering processes
    source: str = "disk"  # disk (the cached dataset) | stream (generated while training)
    stream_capacity: int = 1000  # trajectories a stream holds
    stream_refresh: int = 100  # trajectories replaced at each refresh (capacity: k times it)
    stream_refresh_every: int = 50  # training steps between refreshes (0: never)

    def __post_init__(self):
        check_types(self)
        check_range("seed", self.seed, 0, MAX_SEED)
        check_range("num_trajectories", self.num_trajectories, 2)
        check_range("length", self.length, 1)
        check_range("workers", self.workers, 0)
        if self.source not in DATA_SOURCES:
            raise ValueError(f"source must be one of {list(DATA_SOURCES)}, got {self.source!r}")
        check_range("stream_refresh", self.stream_refresh, 2)
        capacity, refresh = self.stream_capacity, self.stream_refresh
        if capacity < refresh or capacity % refresh:
            raise ValueError(
                f"stream_capacity must be a positive multiple of data.stream_refresh ({refresh}"
                f" trajectories, replaced together), got {capacity}"
            )
        check_range("stream_refresh_every", self.stream_refresh_every, 0)

    def distinct_trajectories(self, total_steps: int) -> int:
        """The distinct trajectories a run of ``total_steps`` training steps sees: the dataset's,
        or the stream's capacity plus its refreshes."""
        if self.source == "disk":
            return self.num_trajectories
        return stream_trajectories(
            self.stream_capacity, self.stream_refresh, self.stream_refresh_every, total_steps
        )


#: ``model.kind``: the paper's flat world model, or PLDM's spatial one
MODEL_KINDS = ("flat", "spatial")


@dataclass(frozen=True)
class ModelConfig:
    """``model``: encoder size, latent size, predictor MLP, IQE shape, two-level map.

    ``kind`` picks the world model: ``"flat"`` (the paper's: a conv encoder into a flat
    ``latent_dim`` vector, an MLP predictor) or ``"spatial"`` (PLDM's shape,
    :mod:`torchrl_jepa.models.spatial`: a fully convolutional encoder into a ``map_channels x
    map_size x map_size`` map, flattened, so ``latent_dim`` is unused and :attr:`latent_size`
    is the map's size; a conv predictor of ``spatial_predictor_layers`` 3x3 convolutions with
    ``spatial_predictor_channels`` hidden channels; the
    value distance on a ``spatial_head_dim`` head over the map). ``spatial_layout_grid`` g > 0
    appends ``g * g`` fixed channels to the map, the task's layout channel pooled to a ``g x g``
    grid per cell (the Wall's walls; ``SpatialEncoder``), which the predictor reads and never
    changes. The ``encoder`` size gives the spatial encoder's conv widths too;
    ``predictor_hidden`` is the flat model's only.
    """

    encoder: str = "small"
    latent_dim: int = 512
    predictor_hidden: tuple[int, ...] = (1024, 512)
    predictor_residual: bool = True
    iqe_dim_per_component: int = 8
    latent_map_hidden: int = 1024
    kind: str = "flat"
    map_channels: int = 16
    map_size: int = 16
    spatial_predictor_channels: int = 32
    spatial_predictor_layers: int = 3
    spatial_head_dim: int = 512
    spatial_layout_grid: int = 0

    def __post_init__(self):
        object.__setattr__(self, "predictor_hidden", tuple(self.predictor_hidden))
        check_types(self)
        if self.encoder not in ENCODER_SIZES:
            raise ValueError(
                f"encoder must be one of {sorted(ENCODER_SIZES)}, got {self.encoder!r}"
            )
        for name in ("latent_dim", "iqe_dim_per_component", "latent_map_hidden"):
            check_range(name, getattr(self, name), 1)
        for width in self.predictor_hidden:
            check_range("predictor_hidden", width, 1)  # each width
        if self.kind not in MODEL_KINDS:
            raise ValueError(f"kind must be one of {list(MODEL_KINDS)}, got {self.kind!r}")
        for name in ("map_channels", "spatial_predictor_channels", "spatial_head_dim"):
            check_range(name, getattr(self, name), 1)
        check_range("spatial_predictor_layers", self.spatial_predictor_layers, 2)
        if self.map_size not in SPATIAL_MAP_SIZES:
            raise ValueError(
                f"map_size must be one of {list(SPATIAL_MAP_SIZES)} (64x64 frames), got"
                f" {self.map_size!r}"
            )
        grids = [2**k for k in range((64 // self.map_size).bit_length())]
        if self.spatial_layout_grid and self.spatial_layout_grid not in grids:
            raise ValueError(
                f"spatial_layout_grid must be 0 (off) or one of {grids} (a power of 2 up to 64 /"
                f" map_size), got {self.spatial_layout_grid!r}"
            )

    @property
    def latent_size(self) -> int:
        """D, the size of the flat latent: ``latent_dim``, or the spatial map's
        ``(map_channels + spatial_layout_grid**2) * map_size**2``."""
        if self.kind == "spatial":
            return (self.map_channels + self.spatial_layout_grid**2) * self.map_size**2
        return self.latent_dim


@dataclass(frozen=True)
class PlannerConfig:
    """``planner``: which planner (``name``: a :data:`~torchrl_jepa.planners.PLANNERS` entry,
    ``"mppi"`` or ``"cem"`` built in), the budget every planner shares (None: the task's), the
    preset of the task's defaults (None: the task's, :func:`~torchrl_jepa.planners.planner_defaults`)
    and ``options``: the ``planner.<name>`` blocks as given (``planner.mppi.temperature``,
    ``planner.cem.num_elites``; null keys are left out: the task's). :meth:`settings` is the
    planner's settings object (an :class:`~torchrl_jepa.planners.MPPIConfig`, a
    :class:`~torchrl_jepa.planners.CEMConfig`, ...) that builds it."""

    name: str = "mppi"
    preset: str | None = None  # None: the task's
    num_samples: int | None = None
    horizon: int | None = None
    iterations: int | None = None
    bf16: bool = True
    options: dict[str, dict[str, Any]] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        check_types(self)
        if self.name not in PLANNERS:
            raise ValueError(f"name must be one of {sorted(PLANNERS)}, got {self.name!r}")
        if self.preset is not None and self.preset not in PLANNER_PRESETS:
            raise ValueError(
                f"preset must be one of {sorted(PLANNER_PRESETS)}, got {self.preset!r}"
            )
        for name in BUDGET_FIELDS:
            check_range(name, getattr(self, name), 1)
        for planner, values in self.options.items():
            if planner not in PLANNERS:
                raise ValueError(f"{planner} is no planner; registered: {sorted(PLANNERS)}")
            valid = list(PLANNERS[planner].option_fields)
            unknown = sorted(set(values) - set(valid))
            if unknown:
                raise _unknown(f"{planner} has no key", unknown, valid)
            if planner != self.name and values:
                raise ValueError(
                    f"{planner}.{sorted(values)[0]} is set, but the planner is {self.name!r}:"
                    f" set planner.name={planner}, or planner.{self.name}.* instead"
                )

    def overrides(self) -> dict[str, Any]:
        """The settings this config sets over the task's defaults: the budget and the
        planner's block (non-null keys)."""
        budget = {k: getattr(self, k) for k in BUDGET_FIELDS if getattr(self, k) is not None}
        return {**budget, **self.options.get(self.name, {})}

    def settings(self, task: Task | None = None):
        """The settings object of the planner: the preset's (or ``task``'s) defaults with
        :meth:`overrides`; invalid values name their key (``planner.cem.num_elites ...``)."""
        defaults = (
            get_planner_config(self.preset) if self.preset is not None else planner_defaults(task)
        )
        spec = get_planner(self.name)
        try:
            return spec.make_settings(defaults, **self.overrides())
        except ValueError as err:
            field = str(err).split(" ", 1)[0]
            if field in BUDGET_FIELDS:
                raise ValueError(f"planner.{err}") from None
            if field in spec.option_fields:
                raise ValueError(f"planner.{self.name}.{err}") from None
            raise ValueError(f"planner.{self.name}: {err}") from None


@dataclass(frozen=True)
class EvalConfig:
    """``eval``: closed-loop MPC, value quality, probes, plots and the training-length curve."""

    seed: int = 1_000_003
    episodes: int = 50
    replan_every: int = 1
    chunk: int = 50
    value_pairs: int = 2000
    probe_frames: int = 3000
    plots: bool = True
    curve_steps: tuple[int, ...] = ()
    curve_episodes: int = 50
    # problems per layout split of the predictor's measure without planning (0: not measured;
    # torchrl_jepa.experiment.prediction_quality, 16 planner-like candidates each)
    prediction_problems: int = 16

    def __post_init__(self):
        object.__setattr__(self, "curve_steps", tuple(self.curve_steps))
        check_types(self)
        check_range("seed", self.seed, 0, MAX_SEED)
        for name in ("episodes", "replan_every", "chunk", "curve_episodes"):
            check_range(name, getattr(self, name), 1)
        check_range("value_pairs", self.value_pairs, 2)
        check_range("probe_frames", self.probe_frames, 0)
        check_range("prediction_problems", self.prediction_problems, 0)
        bad = [s for s in self.curve_steps if s < 1]
        if bad:
            raise ValueError(f"curve_steps must be positive integers, got {bad}")


@dataclass(frozen=True)
class RunConfig:
    """Every group of one run, validated."""

    task: Task
    approach: Approach
    data: DataConfig
    model: ModelConfig
    train: TrainConfig
    planner: PlannerConfig
    eval: EvalConfig
    seed: int = 0
    device: torch.device = dataclasses.field(default_factory=lambda: torch.device("cpu"))


# the recipe config's top-level keys: its groups, and the run's switches
GROUPS = ("task", "approach", "data", "model", "train", "planner", "eval", "logger")
TOP_LEVEL_KEYS = (*GROUPS, "seed", "device", "resume", "force", "run_dir", "scale_name")
LOGGER_KEYS = ("backend", "mode", "project")
LOGGER_BACKENDS = ("wandb", "csv", "none")


def _unknown(where: str, unknown: list[str], valid: list[str]) -> ValueError:
    """``train has no key 'stpes' (did you mean 'steps'?); valid: [...]``."""
    hints = [difflib.get_close_matches(k, valid, n=1) for k in unknown]
    named = ", ".join(
        f"{k!r}" + (f" (did you mean {h[0]!r}?)" if h else "")
        for k, h in zip(unknown, hints, strict=True)
    )
    return ValueError(f"{where} {named}; valid: {sorted(valid)}")


def _group(name: str, cls: type, values: dict[str, Any]):
    """``cls(**values)``, with errors naming the full key ``name.field``."""
    known = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(values) - set(known))
    if unknown:
        raise _unknown(f"{name} has no key", unknown, known)
    try:
        return cls(**values)
    except (TypeError, ValueError) as err:
        raise ValueError(f"{name}.{err}") from None


class ConfigError(ValueError):
    """A recipe setting is unknown or invalid (the message names the full key)."""


def load_config(cfg: Any) -> RunConfig:
    """Build and validate every group of a recipe config (a DictConfig or a plain dict).

    Raises:
        ConfigError: a key is unknown (naming the nearest valid one) or a value invalid.
    """
    try:
        return _load_config(cfg)
    except ConfigError:
        raise
    except ValueError as err:
        raise ConfigError(str(err)) from None


def _load_config(cfg: Any) -> RunConfig:
    from omegaconf import DictConfig, OmegaConf

    try:  # first: the other groups' ${task_attr:...} interpolations read the task
        task = task_from_config(cfg["task"])
    except FieldError as err:  # a field's value: name its full key
        raise ValueError(f"task.{err}") from None
    except ValueError as err:  # an unknown task or option
        raise ValueError(f"task: {err}") from None
    raw = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    _check_run_keys(raw)
    _check_renamed(raw.get("train") or {})
    device = resolve_device(raw.get("device", "auto"))
    for group in ("train", "planner"):  # bf16: auto -> what is fast on the device
        if "bf16" in raw[group]:
            try:
                raw[group] = {**raw[group], "bf16": resolve_bf16(raw[group]["bf16"], device)}
            except ValueError as err:
                raise ValueError(f"{group}.{err}") from None
    try:
        approach = get_approach(raw["approach"]["name"])
    except (KeyError, ValueError) as err:
        raise ValueError(f"approach: {err}") from None
    data = _group("data", DataConfig, raw["data"])
    if data.length is None:
        data = dataclasses.replace(data, length=task.data_length)
    if data.source == "stream" and not task.streamable:
        raise ValueError(
            f"data.source=stream generates trajectories while training, which only the Wall"
            f" tasks (ws, wb) do fast enough; task {task.name!r} reads its dataset from disk:"
            " use data.source=disk"
        )
    planner = _planner_group(raw["planner"])
    if planner.preset is None:  # the task's preset, resolved here only
        planner = dataclasses.replace(planner, preset=task.planner_preset)
    planner.settings()  # every setting valid, before any work
    train = _group("train", TrainConfig, raw["train"]).for_approach(approach)
    joint = not approach.sep  # two_level too: its prediction level trains as pred_VCReg
    if joint and train.predictor_steps is not None and train.predictor_steps < train.steps:
        raise ValueError(
            f"train.predictor_steps must be >= train.steps ({train.steps}) for the joint approach"
            f" {approach.name} (its joint steps update the predictor too), got {train.predictor_steps}"
        )
    batch_losses = [
        name
        for name, spec in ENCODER_LOSSES.items()
        if (name in approach.encoder_losses or spec.joins(train.loss[name]))
        and spec.min_batch_size(train.loss[name]) > train.batch_size
    ]
    if batch_losses:
        raise ValueError(
            f"train.batch_size must be >= 2 for {approach.name} (its {' and '.join(batch_losses)}"
            f" loss takes statistics over the windows of a batch), got {train.batch_size}"
        )
    if not 2 <= train.slice_len <= data.length + 1:
        raise ValueError(
            f"train.slice_len must lie in [2, data.length + 1 = {data.length + 1}], got {train.slice_len}"
        )
    if train.loss.value.random_goals == "layout" and task.layout_key is None:
        raise ValueError(
            "train.loss.value.random_goals='layout' draws goals from the state's layout, but"
            f" task {task.name!r} names no layout key in its data (Task.layout_key)"
        )
    _check_distance_coeff(train, approach)
    _check_wall_weight(train, task)
    _check_encoder_from(train, approach)
    model = _group("model", ModelConfig, raw["model"])
    _check_model(model, approach, task)
    evaluation = _group("eval", EvalConfig, raw["eval"])
    longest = max(train.steps, predictor_updates(train))
    beyond = [s for s in evaluation.curve_steps if s > longest]
    if beyond:
        raise ValueError(
            f"eval.curve_steps {beyond} lie beyond training (its longest phase has {longest}"
            f" steps): use steps up to {longest}"
        )
    return RunConfig(
        task=task,
        approach=approach,
        data=data,
        model=model,
        train=train,
        planner=planner,
        eval=evaluation,
        seed=_seed(raw.get("seed", 0)),
        device=device,
    )


def _check_renamed(train: dict[str, Any]) -> None:
    """A ``train`` key of before the group's blocks (``train.lr``) names its key since."""
    from torchrl_jepa.compat import RENAMED_KEYS

    for key in train:
        if f"train.{key}" in RENAMED_KEYS:
            raise ValueError(renamed_message(f"train.{key}"))


def renamed_message(key: str) -> str:
    """``train.lr is now train.optim.lr (...)`` for a key of :data:`~torchrl_jepa.compat.RENAMED_KEYS`."""
    from torchrl_jepa.compat import RENAMED_KEYS

    return (
        f"{key} is now {RENAMED_KEYS[key]} (train's settings are grouped since 2026-12:"
        " train.optim.* and train.loss.<loss>.*; stored runs of the old keys still load)"
    )


def _planner_group(values: dict[str, Any]) -> PlannerConfig:
    """``planner``: its own keys, and the ``planner.<name>`` block of each registered planner
    (non-null keys only: null is the task's default)."""
    values = dict(values)
    options = {}
    for name in PLANNERS:
        given = values.pop(name, None) or {}
        if not isinstance(given, dict):
            raise ValueError(f"planner.{name} must be a block of settings, got {given!r}")
        options[name] = {k: v for k, v in given.items() if v is not None}
    return _group("planner", PlannerConfig, {**values, "options": options})


def _check_wall_weight(train: TrainConfig, task: Task) -> None:
    """``train.loss.prediction.wall_weight`` != 1 only for a task that labels its steps (the
    Wall) and whose data says what each step tried (no step noise)."""
    weight = train.loss.prediction.wall_weight
    if weight == 1.0:
        return
    if type(task).wall_step_weights is Task.wall_step_weights:
        raise ValueError(
            f"train.loss.prediction.wall_weight={weight} weighs the steps the layout decides, but"
            f" the {task.name} task does not label them (the Wall does): set it to 1"
        )
    if getattr(task, "noise", 0.0) > 0:
        raise ValueError(
            f"train.loss.prediction.wall_weight={weight} needs noise-free steps (the data does"
            f" not hold a step's noise, so a stopped step cannot be told), got task.noise="
            f"{task.noise}: set it to 1"
        )


def _check_distance_coeff(train: TrainConfig, approach: Approach) -> None:
    """``train.loss.prediction.distance_coeff`` > 0 only where it acts: an approach with a value
    distance (not two_level, whose planning space is learned after its predictor) that has a
    predictor-only phase (Sep, or joint with P > E)."""
    coeff = train.loss.prediction.distance_coeff
    if coeff == 0:
        return
    if approach.value_distance is None or approach.two_level:
        raise ValueError(
            f"train.loss.prediction.distance_coeff={coeff} weighs the planning distance between"
            f" predictions and targets, which needs a value distance learned before the"
            f" predictor; approach {approach.name} has none: set it to 0"
        )
    if not approach.sep and predictor_updates(train) == train.steps:
        raise ValueError(
            f"train.loss.prediction.distance_coeff={coeff} acts in the predictor-only phase,"
            f" which the joint approach {approach.name} has only with train.predictor_steps >"
            f" train.steps ({train.steps})"
        )


def _check_encoder_from(train: TrainConfig, approach: Approach) -> None:
    """``train.encoder_from`` only where an encoder phase stands alone, before the predictor's:
    Sep approaches with ``train.steps`` >= 1 (the source run itself is checked by the recipe,
    :func:`~torchrl_jepa.experiment.encoder_source.open_encoder_source`)."""
    if train.encoder_from is None:
        return
    if approach.two_level:
        raise ValueError(
            f"train.encoder_from={train.encoder_from!r} starts after another run's encoder phase,"
            f" which the two-level approach {approach.name} has not: its prediction encoder trains"
            " jointly with the predictor, its planning encoder after it. Set it to null"
        )
    if not approach.sep:
        raise ValueError(
            f"train.encoder_from={train.encoder_from!r} starts after another run's encoder phase,"
            f" which only Sep approaches have: the joint approach {approach.name} trains its"
            " encoder jointly with the predictor. Set it to null"
        )
    if train.steps < 1:
        raise ValueError(
            f"train.encoder_from={train.encoder_from!r} reuses an encoder phase of train.steps"
            " steps: train.steps must be >= 1, got 0"
        )


def _check_model(model: ModelConfig, approach: Approach, task: Task) -> None:
    """The combinations of ``model``, ``approach`` and ``task`` a model cannot build."""
    if model.spatial_layout_grid and model.kind != "spatial":
        raise ValueError(
            f"model.spatial_layout_grid={model.spatial_layout_grid} adds layout channels to the"
            f" spatial model's map: it needs model.kind=spatial, got {model.kind!r}"
        )
    if model.spatial_layout_grid and task.layout_channel is None:
        raise ValueError(
            f"model.spatial_layout_grid={model.spatial_layout_grid} reads the layout from an"
            f" image channel that holds only the layout, and task {task.name!r} has none"
            " (Task.layout_channel): use model.spatial_layout_grid=0"
        )
    if model.kind != "spatial":
        return
    if approach.two_level:
        raise ValueError(
            f"model.kind=spatial does not support the two-level approach {approach.name} (its"
            " latent map h is an MLP over a flat latent): use model.kind=flat"
        )
    if approach.value_distance == "iqe" and model.spatial_head_dim % model.iqe_dim_per_component:
        raise ValueError(
            f"model.spatial_head_dim ({model.spatial_head_dim}) must be a multiple of"
            f" model.iqe_dim_per_component ({model.iqe_dim_per_component}) for the IQE of"
            f" {approach.name}"
        )


def stored_config(cfg: Any, run: RunConfig | None = None) -> dict[str, Any]:
    """The resolved config a run directory stores (``config.json``) and Table 2 compares:
    ``cfg`` resolved, with what :func:`load_config` resolves written in: each group's ``bf16``
    the precision it computes in (not ``auto``), ``planner.preset`` the preset planned with, and
    the value loss's ``train.loss.value.gamma`` / ``expectile`` as the run uses them (from
    ``per_distance`` or the paper's; None for an approach without L_VF, where they change
    nothing; ``per_distance`` None), so that two runs that train alike store the same config."""
    from omegaconf import DictConfig, OmegaConf

    run = load_config(cfg) if run is None else run
    config = OmegaConf.to_container(cfg, resolve=True) if isinstance(cfg, DictConfig) else dict(cfg)
    for group in ("train", "planner"):
        config[group] = {**config[group], "bf16": getattr(run, group).bf16}
    config["planner"]["preset"] = run.planner.preset
    value = run.train.loss.value
    resolved = {"gamma": value.gamma, "expectile": value.expectile, "per_distance": None}
    loss = dict(config["train"].get("loss") or {})
    loss["value"] = {**(loss.get("value") or {}), **resolved}
    config["train"] = {**config["train"], "loss": loss}
    return config


def _check_run_keys(raw: dict[str, Any]) -> None:
    """Top-level keys, the switches, ``run_dir`` and the ``logger`` group (the rest have
    dataclasses)."""
    unknown = sorted(set(raw) - set(TOP_LEVEL_KEYS))
    if unknown:
        raise _unknown("unknown key", unknown, list(TOP_LEVEL_KEYS))
    for switch in ("resume", "force"):
        if switch in raw and not isinstance(raw[switch], bool):
            raise ValueError(f"{switch} must be true or false, got {raw[switch]!r}")
    if "run_dir" in raw and not (isinstance(raw["run_dir"], str) and raw["run_dir"].strip()):
        raise ValueError(f"run_dir must name a directory, got {raw['run_dir']!r}")
    logger = raw.get("logger", {})
    unknown = sorted(set(logger) - set(LOGGER_KEYS))
    if unknown:
        raise _unknown("logger has no key", unknown, list(LOGGER_KEYS))
    if logger.get("backend", "none") not in LOGGER_BACKENDS:
        raise ValueError(
            f"logger.backend must be one of {list(LOGGER_BACKENDS)}, got {logger['backend']!r}"
        )


def _seed(value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"seed must be an integer, got {value!r}")
    check_range("seed", value, 0, MAX_SEED)
    return value
