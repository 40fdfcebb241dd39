"""The main recipe's building blocks (``recipes/offline_vf_jepa.py`` reads top to bottom on them):
validated config groups, builders, the run directory's lifecycle and the report."""

from torchrl_jepa.experiment.build import (
    Models,
    build_planner,
    check_cached_dataset,
    dataset_path,
    make_dataset,
    make_encode,
    make_models,
    make_planner,
    make_sampler,
    make_trainer,
)
from torchrl_jepa.experiment.cli import EXPECTED_ERRORS, expected_errors_exit
from torchrl_jepa.experiment.config import (
    ConfigError,
    DataConfig,
    EvalConfig,
    ModelConfig,
    PlannerConfig,
    RunConfig,
    load_config,
    stored_config,
)
from torchrl_jepa.experiment.prediction_quality import prediction_quality, rollout_quality
from torchrl_jepa.experiment.progress import Stopwatch, TrainingHook, make_loggers
from torchrl_jepa.experiment.report import (
    RunReport,
    curve_point,
    latent_probe,
    prediction,
    run_mpc,
    summary,
    value_gamma,
    value_quality,
)
from torchrl_jepa.experiment.run import (
    CheckpointError,
    RunDir,
    RunDirBusy,
    RunDirConflict,
)
from torchrl_jepa.experiment.schema import recipe_defaults  # registers the recipe's defaults

__all__ = [
    "EXPECTED_ERRORS",
    "ConfigError",
    "DataConfig",
    "EvalConfig",
    "ModelConfig",
    "Models",
    "PlannerConfig",
    "RunConfig",
    "CheckpointError",
    "RunDir",
    "RunReport",
    "RunDirBusy",
    "RunDirConflict",
    "Stopwatch",
    "TrainingHook",
    "check_cached_dataset",
    "curve_point",
    "dataset_path",
    "expected_errors_exit",
    "latent_probe",
    "prediction",
    "prediction_quality",
    "rollout_quality",
    "load_config",
    "recipe_defaults",
    "stored_config",
    "make_dataset",
    "make_encode",
    "make_loggers",
    "make_models",
    "make_planner",
    "build_planner",
    "make_sampler",
    "make_trainer",
    "run_mpc",
    "summary",
    "value_gamma",
    "value_quality",
]
