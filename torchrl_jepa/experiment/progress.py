"""A run's progress while it trains: the step hook (logging, checkpoints, training-length curve
points, the training clock, the stop of an interrupted run), the wall-clock per stage and the
TorchRL loggers."""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import torch

from torchrl_jepa import interrupt
from torchrl_jepa.experiment.run import RunDir
from torchrl_jepa.training import WorldModelTrainer


class TrainingHook:
    """``trainer.fit``'s ``on_step``: logs every 10 steps, checkpoints every
    ``checkpoint_every`` steps, takes curve points at ``curve_steps`` of each phase (with
    ``snapshot(trainer, step_metrics) -> point``), and keeps the training clock without them.
    Inside :func:`torchrl_jepa.interrupt.at_step_boundaries`, a SIGINT/SIGTERM received during a
    step ends training after it: a checkpoint at that step, then
    :class:`~torchrl_jepa.interrupt.Interrupted` (its message says how to resume).

    Args:
        run_dir: where checkpoints and curve points go.
        sampler_rng: the window sampler's generator (checkpointed).
        loggers: torchrl loggers.
        checkpoint_every: steps between checkpoints.
        curve_steps: steps of each phase at which to call ``snapshot``.
        snapshot: the curve-point evaluation.
    """

    def __init__(
        self,
        run_dir: RunDir,
        sampler_rng: torch.Generator,
        loggers: list,
        checkpoint_every: int,
        curve_steps: tuple[int, ...] = (),
        snapshot: Callable[[WorldModelTrainer, dict], dict] | None = None,
    ) -> None:
        self.run_dir, self.sampler_rng, self.loggers = run_dir, sampler_rng, loggers
        self.checkpoint_every, self.curve_steps = checkpoint_every, set(curve_steps)
        self.snapshot = snapshot
        self._start = time.perf_counter()
        self._curve_seconds = 0.0  # spent on curve points in this process: not training time

    def train_seconds(self) -> float:
        elapsed = time.perf_counter() - self._start - self._curve_seconds
        return self.run_dir.train_seconds_before + elapsed

    def checkpoint(self, trainer: WorldModelTrainer) -> None:
        """Save a checkpoint (with the training seconds so far)."""
        self.run_dir.save_checkpoint(trainer, self.sampler_rng, self.train_seconds())

    def __call__(self, trainer: WorldModelTrainer, step_metrics: dict[str, float]) -> None:
        step = trainer.global_step
        if step % 10 == 0 or trainer.done:
            for logger in self.loggers:
                logger.log_metrics({f"train/{k}": v for k, v in step_metrics.items()}, step)
        saved = True
        if step_metrics["phase_step"] in self.curve_steps and not trainer.done and self.snapshot:
            point = self.snapshot(trainer, step_metrics)
            self.run_dir.curve.append(point)
            self._curve_seconds += point["seconds"]
            self.checkpoint(trainer)  # the point is never recomputed after a resume
        elif step % self.checkpoint_every == 0 and not trainer.done:
            self.checkpoint(trainer)
        else:
            saved = False
        if (signum := interrupt.pending()) is not None:  # at this step boundary: stop
            interrupt.stop()  # further signals wait for this checkpoint
            if not saved:
                self.checkpoint(trainer)
            raise interrupt.Interrupted(
                signum,
                f" at step {step}/{trainer.total_steps}, checkpoint {self.run_dir.checkpoint_path}",
                "re-run the same command to resume from it",
            )


class Stopwatch(dict):
    """``seconds = Stopwatch(); with seconds("data"): ...`` accumulates wall-clock per name."""

    def __call__(self, name: str):
        watch = self

        class _Lap:
            def __enter__(self):
                self.tic = time.perf_counter()

            def __exit__(self, *exc):
                watch[name] = watch.get(name, 0.0) + time.perf_counter() - self.tic

        return _Lap()


def run_name(run_dir: str | Path) -> str:
    """A run's name for its loggers: the last three parts of its directory
    (``wb-fixed-VF_quasi-default-seed0``), so that two directories never share a W&B id."""
    return "-".join(Path(run_dir).resolve().parts[-3:])


def make_loggers(run_dir: Path, backend: str, hparams: dict, wandb: dict) -> list:
    """torchrl.record loggers, named by :func:`run_name`: CSV (``backend`` csv or wandb) and
    wandb (offline by default)."""
    from torchrl.record.loggers import get_logger

    name = run_name(run_dir)
    loggers = []
    if backend in ("wandb", "csv"):
        loggers.append(get_logger("csv", logger_name=str(run_dir / "logs"), experiment_name=name))
    if backend == "wandb":
        kwargs = {**wandb, "dir": str(run_dir), "id": name.replace(".", "_"), "resume": "allow"}
        loggers.append(
            get_logger("wandb", logger_name=str(run_dir), experiment_name=name, wandb_kwargs=kwargs)
        )
    for logger in loggers:
        logger.log_hparams(hparams)
    return loggers
