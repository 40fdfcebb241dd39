"""Builders of a run, from its validated :class:`~torchrl_jepa.experiment.config.RunConfig`,
through the library's own factories (``make_encoder``, ``make_distance``, the trainer, the
planner)."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import torch
from torch import nn
from torchrl.modules.planners import MPCPlannerBase

from torchrl_jepa.data import (
    FORMAT_VERSION,
    DatasetFormatError,
    DatasetSettingsError,
    OfflineDataset,
    TrajectoryStream,
    check_replaceable,
    check_writable,
    load_dataset,
    save_dataset,
)
from torchrl_jepa.data.format import read_meta
from torchrl_jepa.device import autocast, module_device
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.experiment.config import RunConfig
from torchrl_jepa.experiment.lock import DirectoryBusy, DirectoryLock
from torchrl_jepa.models import MappedDistance, Predictor, make_distance, make_encoder
from torchrl_jepa.models.encoders import ENCODER_SIZES
from torchrl_jepa.models.spatial import SpatialEncoder, SpatialHead, SpatialPredictor
from torchrl_jepa.planners.registry import get_planner
from torchrl_jepa.training import WindowSampler, WorldModelTrainer


def dataset_path(run: RunConfig) -> Path:
    d = run.data
    return Path(d.root) / run.task.dataset_name(d.num_trajectories, d.length, d.seed)


def check_cached_dataset(run: RunConfig) -> None:
    """Raise :class:`~torchrl_jepa.data.DatasetError` if the run's cached dataset has a damaged
    ``meta.json`` (cheap: no array is read); a missing cache or one of an older format passes
    (:func:`make_dataset` generates it)."""
    path = dataset_path(run)
    if path.exists():
        with contextlib.suppress(DatasetFormatError):
            read_meta(path)


def _check_settings(run: RunConfig, dataset: OfflineDataset, path: Path) -> None:
    """Raise :class:`~torchrl_jepa.data.DatasetSettingsError` unless ``dataset`` was generated
    with the run's trajectory count, length and seed (and DatasetError for another task)."""
    d = run.data
    run.task.check_meta(
        dataset.meta, path, num_trajectories=d.num_trajectories, length=d.length, seed=d.seed
    )


def cached_dataset(run: RunConfig, path: Path, say: bool = True) -> OfflineDataset | None:
    """The cached dataset at ``path`` if it is the run's; None when it is missing, written in
    an older format or generated with other settings (with ``say``, it prints which); a corrupt
    cache, or one of another task or layout mode, raises
    :class:`~torchrl_jepa.data.DatasetError`."""
    if not path.exists():
        return None
    try:
        dataset = load_dataset(path)
    except DatasetFormatError as err:
        if not (isinstance(err.version, int) and err.version < FORMAT_VERSION):
            raise
        if say:
            print(f"regenerating {path}: written in format {err.version}, read {FORMAT_VERSION}")
        return None
    try:
        _check_settings(run, dataset, path)
    except DatasetSettingsError as err:  # the cache's name stands for the run's settings
        if say:
            print(f"regenerating {path}: it holds {', '.join(err.differing)}")
        return None
    return dataset


@contextmanager
def _generation_lock(path: Path, poll_s: float = 2.0) -> Iterator[None]:
    """Hold ``.NAME.lock`` beside the dataset ``path`` while it is generated, waiting for
    another process that holds it (parallel runs of one task: one generates, the others wait,
    then load its dataset)."""
    lock = DirectoryLock(path.parent / f".{path.name}.lock", f"the dataset {path}")
    waiting = False
    while True:
        try:
            lock.acquire()
            break
        except DirectoryBusy:
            if not waiting:
                print(f"waiting for another process to finish writing {path}", flush=True)
                waiting = True
            time.sleep(poll_s)
    try:
        yield
    finally:
        lock.release()


def make_stream(run: RunConfig) -> TrajectoryStream:
    """``data.source=stream``: the run's :class:`~torchrl_jepa.data.TrajectoryStream` of the
    task's trajectories (its train layouts), generated in memory as training reaches them."""
    task, d = run.task, run.data
    generate = functools.partial(task.generate, length=d.length, progress=False, workers=d.workers)
    return TrajectoryStream(
        generate, d.stream_capacity, d.stream_refresh, d.stream_refresh_every, seed=d.seed
    )


def make_dataset(run: RunConfig, progress: bool = True) -> OfflineDataset | TrajectoryStream:
    """Load the task's dataset, generating and caching it first if it is missing, written by an
    older version of the library (an older format) or generated with other settings than the
    run's (trajectory count, length, seed: it says which); a corrupt cache, or one of another
    task or layout mode, is refused (:class:`~torchrl_jepa.data.DatasetError`). Parallel runs
    that need the same dataset generate it once: the others wait, then load it. With
    ``data.source=stream``: the run's stream (:func:`make_stream`; nothing on disk)."""
    if run.data.source == "stream":
        return make_stream(run)
    task, d, path = run.task, run.data, dataset_path(run)
    dataset = cached_dataset(run, path, say=False)
    if dataset is not None:
        return dataset
    check_writable(path, task.dataset_bytes(d.num_trajectories, d.length))  # before minutes
    with _generation_lock(path):
        dataset = cached_dataset(run, path)  # another process may have written it meanwhile
        if dataset is None:
            if path.exists():
                check_replaceable(path)
            data, meta = task.generate(d.num_trajectories, d.seed, d.length, progress, d.workers)
            save_dataset(data, meta, path, overwrite=path.exists())
            dataset = load_dataset(path)
            _check_settings(run, dataset, path)
    return dataset


@dataclass
class Models:
    """The networks of a run. ``planning_encoder`` and ``latent_map`` exist for two-level
    approaches only (their planning distance is ``d(h(z), h(z_g))``)."""

    encoder: nn.Module
    predictor: nn.Module
    value_distance: nn.Module | None
    planning_distance: nn.Module
    planning_encoder: nn.Module | None = None
    latent_map: nn.Module | None = None

    def to(self, device: torch.device) -> Models:
        """Every network on ``device`` (in place; returns self)."""
        for field in dataclasses.fields(self):
            module = getattr(self, field.name)
            if module is not None:
                module.to(device)
        return self


def _make_spatial_models(run: RunConfig) -> Models:
    """``model.kind=spatial``: the fully convolutional encoder, the conv predictor, and the value
    distance (and so the VF family's planning distance) measured on a head over the map."""
    m, task, approach = run.model, run.task, run.approach  # combinations: checked by load_config
    encoder = SpatialEncoder(
        task.in_channels,
        ENCODER_SIZES[m.encoder],
        m.map_channels,
        m.map_size,
        task.proprio_dim,
        layout_channel=task.layout_channel,
        layout_grid=m.spatial_layout_grid,
    )
    shape = encoder.latent_shape
    value_distance = None
    if approach.value_distance is not None:
        kwargs = {}
        if approach.value_distance == "iqe":
            kwargs = {"dim_per_component": m.iqe_dim_per_component}
        distance = make_distance(approach.value_distance, m.spatial_head_dim, **kwargs)
        value_distance = MappedDistance(SpatialHead(shape, m.spatial_head_dim), distance)
    if approach.planning_distance == "squared":
        planning_distance = make_distance("squared", encoder.latent_dim)
    else:
        planning_distance = value_distance or make_distance("euclidean", encoder.latent_dim)
    predictor = SpatialPredictor(
        shape,
        task.action_dim,
        m.spatial_predictor_channels,
        residual=m.predictor_residual,
        layers=m.spatial_predictor_layers,
        static_channels=encoder.layout_channels,
    )
    return Models(encoder, predictor, value_distance, planning_distance).to(run.device)


def make_models(run: RunConfig) -> Models:
    """The encoder(s), predictor, value distance of L_VF and planning distance of the approach
    (``model.kind``: the flat model, or the spatial one of :mod:`torchrl_jepa.models.spatial`)."""
    m, task, approach = run.model, run.task, run.approach
    if m.kind == "spatial":
        return _make_spatial_models(run)
    d = m.latent_dim

    def encoder() -> nn.Module:
        return make_encoder(m.encoder, task.in_channels, task.proprio_dim, d)

    value_distance = None
    if approach.value_distance == "iqe":
        value_distance = make_distance("iqe", d, dim_per_component=m.iqe_dim_per_component)
    elif approach.value_distance is not None:
        value_distance = make_distance(approach.value_distance, d)
    if approach.planning_distance == "squared":
        planning_distance = make_distance("squared", d)
    else:
        planning_distance = value_distance or make_distance("euclidean", d)
    models = Models(
        encoder=encoder(),
        predictor=Predictor(d, task.action_dim, m.predictor_hidden, residual=m.predictor_residual),
        value_distance=value_distance,
        planning_distance=planning_distance,
    )
    if approach.two_level:
        models.planning_encoder = encoder()
        hidden = m.latent_map_hidden
        models.latent_map = nn.Sequential(nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, d))
        models.planning_distance = MappedDistance(models.latent_map, value_distance)
    return models.to(run.device)


def make_trainer(run: RunConfig, models: Models) -> WorldModelTrainer:
    return WorldModelTrainer(
        run.approach,
        models.encoder,
        models.predictor,
        models.value_distance,
        run.train,
        planning_encoder=models.planning_encoder,
        latent_map=models.latent_map,
        input_keys=run.task.encoder_inputs(),
    )


def step_weights(run: RunConfig):
    """L_pred's per-step weights of ``train.loss.prediction.wall_weight`` (None at 1: none)."""
    weight = run.train.loss.prediction.wall_weight
    if weight == 1.0:
        return None
    return functools.partial(run.task.wall_step_weights, weight=weight)


def make_sampler(
    run: RunConfig,
    trainer: WorldModelTrainer,
    dataset: OfflineDataset | TrajectoryStream,
    generator: torch.Generator,
    skip: int = 0,
) -> WindowSampler:
    """Windows of frames (latents in frozen-encoder phases), trajectory goals if configured.
    A stream is moved to the trainer's step here; it says how many trajectories the run sees.
    ``skip``: batches drawn and discarded first (:meth:`WindowSampler.skip`: the E batches of
    the encoder phase that a run of ``train.encoder_from`` did not train itself)."""
    t = run.train
    if isinstance(dataset, TrajectoryStream):
        d = run.data
        print(
            f"streaming {d.distinct_trajectories(trainer.total_steps)} distinct"
            f" trajectories over {trainer.total_steps} steps ({d.stream_capacity} held,"
            f" {d.stream_refresh} replaced every {d.stream_refresh_every or 'never'} steps)",
            flush=True,
        )
    sampler = WindowSampler(
        trainer,
        dataset,
        t.batch_size,
        t.slice_len,
        generator=generator,
        bf16=t.bf16,
        layout_key=run.task.layout_key,
        step_weights=step_weights(run),
    )
    if skip:
        tic = time.perf_counter()
        sampler.skip(skip)
        print(
            f"drew the {skip} batches of the encoder phase again to position the sampler's"
            f" generator ({time.perf_counter() - tic:.1f} s)",
            flush=True,
        )
    return sampler


def make_encode(encoder: nn.Module, bf16: bool):
    """``(pixels[, velocity]) -> z`` in eval mode on the encoder's device (inputs are moved
    there; latents come out float32, on that device), bf16 autocast when asked."""
    encoder.eval()
    device = module_device(encoder)

    def encode(pixels: torch.Tensor, *proprio: torch.Tensor) -> torch.Tensor:
        inputs = [x.to(device, non_blocking=True) for x in (pixels, *proprio)]
        with torch.no_grad(), autocast(device, bf16):
            return encoder(*inputs)

    return encode


def build_planner(run: RunConfig, env: LatentGoalEnv, seed: int):
    """The ``planner.name`` planner (:data:`~torchrl_jepa.planners.PLANNERS`: MPPI, CEM, or one
    registered) over ``env``, from its settings object (:meth:`PlannerConfig.settings`: the
    task's defaults, the budget and the ``planner.<name>`` block). The one builder of the recipe
    (:func:`make_planner`) and of the planning ladder's oracle rows."""
    return get_planner(run.planner.name).build(env, run.planner.settings(run.task), seed=seed)


def make_planner(
    run: RunConfig, predictor: nn.Module, planning_distance: nn.Module, seed: int
) -> MPCPlannerBase:
    """:func:`build_planner` over the learned model wrapped as a :class:`LatentGoalEnv` (the
    task's action bound; bf16 imagined states if ``planner.bf16``)."""
    predictor.eval()
    env = LatentGoalEnv(
        predictor,
        planning_distance,
        latent_dim=run.model.latent_size,
        action_dim=run.task.action_dim,
        action_bound=run.task.action_bound,
        device=run.device,
        predictor_dtype=torch.bfloat16 if run.planner.bf16 else None,
    )
    return build_planner(run, env, seed)
