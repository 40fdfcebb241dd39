"""Builders of the main recipe (TorchRL ``sota-implementations`` style: the script stays short)."""

from __future__ import annotations

import json
import os
import uuid
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torch import nn

from torchrl_jepa.approaches import ALL_APPROACHES, Approach, get_approach
from torchrl_jepa.data import OfflineDataset, load_dataset, save_dataset
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.models import (
    IQE,
    EuclideanDistance,
    MappedDistance,
    Predictor,
    SquaredDistance,
    StateEncoder,
)
from torchrl_jepa.planners.mppi import PRESETS as PLANNER_PRESETS
from torchrl_jepa.planners.mppi import MPPIPlanner
from torchrl_jepa.tasks import register_config_resolvers, task_from_config
from torchrl_jepa.training import TrainConfig, WorldModelTrainer

register_config_resolvers()  # ${task_attr:...} in the recipe's yaml

ENCODER_WIDTHS = {"big": (32, 64, 128, 176), "small": (16, 32, 64, 32), "tiny": (8, 16, 16, 16)}


# ------------------------------------------------------------------------------------ config
def validate_config(cfg: DictConfig) -> Approach:
    """Fail before any work, with a message naming the offending key."""
    task_from_config(cfg.task)  # raises on an unknown task or option
    if cfg.approach.name not in ALL_APPROACHES:
        raise ValueError(
            f"approach={cfg.approach.name!r} is unknown; valid: {list(ALL_APPROACHES)}"
        )
    for key in (
        "train.steps",
        "train.batch_size",
        "data.num_trajectories",
        "eval.episodes",
        "eval.replan_every",
        "eval.curve_episodes",
    ):
        value = OmegaConf.select(cfg, key)
        if value is None or value < (0 if key == "train.steps" else 1):
            raise ValueError(
                f"{key} must be {'>= 0' if key == 'train.steps' else '>= 1'}, got {value}"
            )
    if cfg.train.predictor_steps is not None and cfg.train.predictor_steps < 0:
        raise ValueError(f"train.predictor_steps must be >= 0, got {cfg.train.predictor_steps}")
    bad_steps = [s for s in cfg.eval.curve_steps if not isinstance(s, int) or s < 1]
    if bad_steps:
        raise ValueError(f"eval.curve_steps must be positive integers, got {bad_steps}")
    for key in ("train.gamma", "train.expectile"):
        value = OmegaConf.select(cfg, key)
        if value is not None and not 0 < value < 1:
            raise ValueError(f"{key} must lie in (0, 1), got {value}")
    if cfg.model.encoder not in ENCODER_WIDTHS:
        raise ValueError(f"model.encoder={cfg.model.encoder!r}; valid: {list(ENCODER_WIDTHS)}")
    if cfg.planner.preset not in PLANNER_PRESETS:
        raise ValueError(f"planner.preset={cfg.planner.preset!r}; valid: {sorted(PLANNER_PRESETS)}")
    if not 2 <= cfg.train.slice_len <= cfg.data.length + 1:
        raise ValueError(
            f"train.slice_len must lie in [2, data.length + 1], got {cfg.train.slice_len}"
        )
    return get_approach(cfg.approach.name)


# ------------------------------------------------------------------------------------ data
def dataset_path(cfg: DictConfig) -> Path:
    task = task_from_config(cfg.task)
    d = cfg.data
    return Path(d.root) / task.dataset_name(d.num_trajectories, d.length, d.seed)


def make_dataset(cfg: DictConfig, progress: bool = True) -> OfflineDataset:
    """Load the task's dataset, generating and caching it first if it is missing."""
    task, path = task_from_config(cfg.task), dataset_path(cfg)
    if not path.exists():
        d = cfg.data
        data, meta = task.generate(d.num_trajectories, d.seed, d.length, progress, d.workers)
        save_dataset(data, meta, path)
    ds = load_dataset(path)
    task.check_meta(ds.meta, path)
    return ds


# ------------------------------------------------------------------------------------ models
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


def make_models(cfg: DictConfig, approach: Approach) -> Models:
    """The encoder(s), predictor, value distance of L_VF and planning distance of ``approach``."""
    d = cfg.model.latent_dim
    task = task_from_config(cfg.task)

    def encoder() -> StateEncoder:
        return StateEncoder(
            in_channels=task.in_channels,
            widths=ENCODER_WIDTHS[cfg.model.encoder],
            latent_dim=d,
            proprio_dim=task.proprio_dim,
        )

    models = Models(
        encoder=encoder(),
        predictor=Predictor(
            latent_dim=d,
            action_dim=task.action_dim,
            hidden_dims=tuple(cfg.model.predictor_hidden),
            residual=cfg.model.predictor_residual,
        ),
        value_distance=None,
        planning_distance=EuclideanDistance(),
    )
    k = cfg.model.iqe_dim_per_component
    models.value_distance = {
        "euclidean": EuclideanDistance,
        "iqe": lambda: IQE(d // k, k),
        None: lambda: None,
    }[approach.value_distance]()
    if approach.planning_distance == "squared":
        models.planning_distance = SquaredDistance()
    elif models.value_distance is not None:
        models.planning_distance = models.value_distance
    if approach.two_level:
        models.planning_encoder = encoder()
        hidden = cfg.model.latent_map_hidden
        models.latent_map = nn.Sequential(nn.Linear(d, hidden), nn.GELU(), nn.Linear(hidden, d))
        models.planning_distance = MappedDistance(models.latent_map, models.value_distance)
    return models


def make_trainer(cfg: DictConfig, approach: Approach, models: Models) -> WorldModelTrainer:
    config = TrainConfig(**OmegaConf.to_container(cfg.train, resolve=True))
    return WorldModelTrainer(
        approach,
        models.encoder,
        models.predictor,
        models.value_distance,
        config,
        planning_encoder=models.planning_encoder,
        latent_map=models.latent_map,
    )


def make_encode(encoder: nn.Module, bf16: bool):
    """``(pixels[, velocity]) -> z`` in eval mode, bf16 autocast on CPU when asked (latents come
    out float32)."""
    encoder.eval()

    def encode(pixels: torch.Tensor, *proprio: torch.Tensor) -> torch.Tensor:
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return encoder(pixels, *proprio)

    return encode


def make_planner(
    cfg: DictConfig, predictor: nn.Module, planning_distance: nn.Module, seed: int
) -> MPPIPlanner:
    predictor.eval()
    task = task_from_config(cfg.task)
    env = LatentGoalEnv(
        predictor,
        planning_distance,
        latent_dim=cfg.model.latent_dim,
        action_dim=task.action_dim,
        action_bound=task.action_bound,
        predictor_dtype=torch.bfloat16 if cfg.planner.bf16 else None,
    )
    overrides = {
        k: cfg.planner[k]
        for k in ("num_samples", "horizon", "iterations")
        if cfg.planner[k] is not None
    }
    return MPPIPlanner(
        env,
        cfg.planner.preset,
        seed=seed,
        **overrides,
    )


# ------------------------------------------------------------------------------------ files
def atomic_write_json(path: str | os.PathLike, payload: dict[str, Any]) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "w") as f:
        json.dump(payload, f, indent=2, sort_keys=True, default=float)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_torch_save(obj: Any, path: str | os.PathLike) -> None:
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    with open(tmp, "wb") as f:
        torch.save(obj, f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
