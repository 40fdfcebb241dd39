"""A run directory's lifecycle: its configuration, finished-run check, resume and checkpoints
(the step hook that writes them during training: :mod:`torchrl_jepa.experiment.progress`).

Layout of a run directory::

    RUN_DIR/
      .lock                 # host and PID of the process writing the run (one writer)
      config.json           # the settings of the run that owns the directory (its identity)
      config.full.json      # every setting, as resolved (the run's tools rebuild it from here)
      metrics.json          # written last: its presence marks a finished run
      metrics.previous.json # a list: the numbers of each earlier evaluation (re-evaluations)
      checkpoints/last.pt   # trainer + sampler RNG + training seconds + curve points
      checkpoints/prev.pt   # the checkpoint before it (the fallback of a corrupt last.pt)
      logs/                 # torchrl CSV logger (and wandb, offline by default)
      plots/*.png

A run directory belongs to one configuration (its identity:
:func:`~torchrl_jepa.experiment.identity.result_config`): re-entering it with settings that
change results is refused, listing the differing keys, except that a change of evaluation
settings only (``identity.EVALUATION_KEYS``) re-evaluates the trained model from its checkpoint
(the earlier ``metrics.json`` joins ``metrics.previous.json``). A run that continues with other
values of ``identity.NOT_BIT_EXACT_KEYS`` (threads, compile, device) is warned about.
"""

from __future__ import annotations

import json
import shutil
import warnings
from pathlib import Path
from typing import Any

import torch

from torchrl_jepa import compat
from torchrl_jepa.experiment.identity import (
    EVALUATION_KEYS,
    NOT_BIT_EXACT_KEYS,
    config_differences,
    differing_keys,
    flatten,
    is_under,
    result_config,
)
from torchrl_jepa.experiment.lock import DirectoryBusy, DirectoryLock
from torchrl_jepa.io import atomic_torch_save, atomic_write_bytes, atomic_write_json
from torchrl_jepa.training import WorldModelTrainer


class RunDirConflict(ValueError):
    """A run directory holds a run of another configuration."""


RunDirBusy = DirectoryBusy  # another live process is writing the run directory


class CheckpointError(RuntimeError):
    """No checkpoint of a run directory can be loaded."""


# files a run writes (all a ``resume=false`` discards; anything else in the directory is left)
RUN_FILES = ("metrics.json", "metrics.previous.json", "checkpoints/last.pt", "checkpoints/prev.pt")
RUN_FOLDERS = ("logs", "wandb", *compat.LEGACY_RUN_FOLDERS)
RUN_GLOBS = ("plots/*.png", *compat.LEGACY_RUN_GLOBS)


def _switch(name: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise ValueError(f"{name} must be true or false, got {value!r}")
    return value


class RunDir:
    """One run's directory (see the module doc), locked for this process while it lives.

    Args:
        path: the run directory (created).
        resume: continue from ``checkpoints/last.pt`` and report a finished run instead of
            redoing it; False discards an earlier run in ``path`` (its files only) and starts
            over.
        force: redo a finished run (its checkpoint still resumes training when ``resume``).
        config: the run's resolved config; when given, it is compared with the stored one
            (:class:`RunDirConflict` on a difference that changes results) and stored.

    Raises:
        RunDirBusy: another live process writes ``path`` (the message names it).
        RunDirConflict: ``path`` holds a run of another configuration, or one whose
            ``config.json`` is unreadable (and ``resume``).
    """

    def __init__(
        self,
        path: str | Path,
        resume: bool = True,
        force: bool = False,
        config: dict[str, Any] | None = None,
    ) -> None:
        self.path = Path(path)
        self.resume, self.force = _switch("resume", resume), _switch("force", force)
        self.metrics_path = self.path / "metrics.json"
        self.previous_metrics_path = self.path / "metrics.previous.json"
        self.config_path = self.path / "config.json"
        self.full_config_path = self.path / "config.full.json"
        self.checkpoint_path = self.path / "checkpoints" / "last.pt"
        self.previous_checkpoint_path = self.path / "checkpoints" / "prev.pt"
        self.curve: list[dict] = []  # training-length curve points, kept in the checkpoint
        self.train_seconds_before = 0.0  # training time of earlier processes (resumed runs)
        self.path.mkdir(parents=True, exist_ok=True)
        self._lock = DirectoryLock(self.path / ".lock", f"run directory {self.path}")
        self._lock.acquire()
        try:
            if config is not None:
                self._claim(config)
            (self.path / "checkpoints").mkdir(exist_ok=True)
            for leftover in (self.path / "checkpoints").glob(".*.tmp"):  # a write killed midway
                leftover.unlink(missing_ok=True)
        except BaseException:
            self.release()
            raise

    def release(self) -> None:
        """Release the directory (done at exit too): another process may then write it."""
        self._lock.release()

    def __enter__(self) -> RunDir:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    # ---- which configuration owns the directory
    def _has_run(self) -> bool:
        return self.metrics_path.exists() or any(
            p.exists() for p in (self.checkpoint_path, self.previous_checkpoint_path)
        )

    def stored_config(self) -> dict[str, Any] | None:
        """The owner's :func:`result_config`: ``config.json``, else (directories written before
        it existed) the ``config`` a finished run's ``metrics.json`` holds; None if neither.

        Raises:
            RunDirConflict: ``config.json`` exists but is unreadable, and the directory holds
                a run (the message names the file and the remedy).
        """
        if self.config_path.exists():
            try:
                stored = json.loads(self.config_path.read_text())
                if not isinstance(stored, dict):
                    raise ValueError("not a JSON object")
            except (OSError, ValueError) as err:
                if not self._has_run():
                    return None  # nothing to protect: the new run's config replaces it
                raise RunDirConflict(
                    f"{self.config_path} is not readable ({err}): the run in {self.path} cannot"
                    " be checked against this run's settings. Pass resume=false to discard"
                    f" that run and start over, or pass run_dir=<another directory>"
                ) from None
            return compat.resolved_value_settings(stored)
        stored = compat.config_from_metrics(self.metrics_path)
        return None if stored is None else result_config(stored)

    def _claim(self, config: dict[str, Any]) -> None:
        """Check ``config`` against the directory's owner, then record it (``config.json``,
        ``config.full.json``) unless the process only reports a finished run of it."""
        identity = result_config(config)
        if not self.resume:
            if self._has_run():
                print(f"resume=false: discarding the earlier run in {self.path}")
            self._discard()
        elif (stored := self.stored_config()) is not None:
            diffs = config_differences(stored, identity)
            if diffs and all(
                is_under(k, EVALUATION_KEYS) for k in differing_keys(stored, identity)
            ):
                self._re_evaluate(diffs)
            elif diffs:
                raise RunDirConflict(
                    f"run directory {self.path} holds a run of another configuration:\n  "
                    + "\n  ".join(diffs)
                    + f"\nits numbers are not this run's: pass run_dir=<another directory>, or"
                    f" resume=false to discard that run and start over (or delete {self.path})"
                )
            if not diffs and self.metrics_path.exists() and not self.force:
                return  # a finished run, only reported: the directory stays as it is
            self._warn_not_bit_exact(config)
        elif self._has_run():
            warnings.warn(
                f"{self.path} was written without its config (an older version): it cannot be"
                " checked against this run's settings and is adopted as it is",
                stacklevel=3,
            )
        atomic_write_json(self.config_path, identity)
        atomic_write_json(self.full_config_path, config)

    def _discard(self) -> None:
        """Remove the files of an earlier run (:data:`RUN_FILES` ...), nothing else."""
        for name in RUN_FILES:
            (self.path / name).unlink(missing_ok=True)
        for name in RUN_FOLDERS:
            if (self.path / name).is_dir():
                shutil.rmtree(self.path / name)
        for pattern in RUN_GLOBS:
            for file in self.path.glob(pattern):
                file.unlink()

    def _re_evaluate(self, diffs: list[str]) -> None:
        if not self.metrics_path.exists():  # interrupted: training has not finished
            print(
                f"{self.path}: the evaluation settings changed ({'; '.join(diffs)}); training"
                " resumes from its checkpoint, then the new settings evaluate it"
            )
            return
        print(
            f"re-evaluating {self.path} (training is kept): {'; '.join(diffs)}; the earlier"
            f" numbers join {self.previous_metrics_path.name}"
        )
        history = self.previous_metrics()
        history.append(json.loads(self.metrics_path.read_text()))
        atomic_write_bytes(self.previous_metrics_path, json.dumps(history, indent=2).encode())
        self.metrics_path.unlink()

    def previous_metrics(self) -> list[dict]:
        """The metrics of each earlier evaluation, oldest first (``metrics.previous.json``; a
        directory written before it was a list holds one)."""
        try:
            return compat.metrics_history(json.loads(self.previous_metrics_path.read_text()))
        except (OSError, ValueError):
            return []

    def _warn_not_bit_exact(self, config: dict[str, Any]) -> None:
        if not self._has_run():
            return  # nothing computed yet
        try:
            before = flatten(json.loads(self.full_config_path.read_text()))
        except (OSError, ValueError):
            return
        now = flatten(config)
        changed = [
            f"{k} {before[k]} -> {now[k]}"
            for k in NOT_BIT_EXACT_KEYS
            if k in before and k in now and before[k] != now[k]
        ]
        if changed:
            warnings.warn(
                f"{self.path} continues with {', '.join(changed)}: its numbers will match an"
                " uninterrupted run's only closely, not bit-exact (these settings change the"
                " order of float reductions)",
                stacklevel=4,
            )

    # ---- finished runs
    def finished_metrics(self) -> dict | None:
        """The metrics of a finished run to report instead of redoing it (None: run it)."""
        if not (self.metrics_path.exists() and self.resume and not self.force):
            return None
        try:
            metrics = json.loads(self.metrics_path.read_text())
            if isinstance(metrics, dict) and {"mpc", "budget", "seconds"} <= metrics.keys():
                return metrics
        except json.JSONDecodeError:
            pass
        # not a finished run: redo its end
        print(f"{self.metrics_path} is unreadable; finishing the run again from its checkpoint")
        return None

    # ---- checkpoints
    def restore(self, trainer: WorldModelTrainer, sampler_rng: torch.Generator) -> None:
        """Load the newest checkpoint that fits ``trainer`` (``last.pt``, else ``prev.pt`` with
        a warning) into it and ``sampler_rng`` (if resuming). A checkpoint fits when it loads,
        was written by the recipe, and its models and phase lengths are the trainer's.

        Raises:
            CheckpointError: checkpoints exist but none fits (names each file, why, and the
                remedy).
        """
        if not self.resume:
            return
        errors = []
        for path in (self.checkpoint_path, self.previous_checkpoint_path):
            if not path.exists():
                continue
            try:
                state = torch.load(path, weights_only=False, map_location="cpu")
                if not isinstance(state, dict) or not {"trainer", "sampler_rng"} <= state.keys():
                    raise ValueError("not a checkpoint of this recipe")
                trainer.load_state_dict(state["trainer"])
                sampler_rng.set_state(state["sampler_rng"])
            except Exception as err:  # noqa: BLE001 - any file that does not fit: try the next
                errors.append((path, f"{type(err).__name__}: {_reason(err)}"))
                continue
            if errors:
                warnings.warn(
                    f"{errors[0][0]} cannot be loaded ({errors[0][1]}); resuming from the"
                    f" previous checkpoint {path}",
                    stacklevel=2,
                )
            self.train_seconds_before = state["train_seconds"]
            self.curve = state.get("curve", [])
            print(f"resuming from {path} at step {trainer.global_step}/{trainer.total_steps}")
            return
        if errors:
            raise CheckpointError(
                f"no checkpoint of {self.path} fits this run:\n  "
                + "\n  ".join(f"{path}: {why}" for path, why in errors)
                + f"\npass resume=false to start the run over, or delete {self.path}"
            )

    def save_checkpoint(
        self, trainer: WorldModelTrainer, sampler_rng: torch.Generator, train_seconds: float
    ) -> None:
        """Write ``last.pt`` atomically, keeping the one before as ``prev.pt``."""
        state = {
            "trainer": trainer.state_dict(),
            "sampler_rng": sampler_rng.get_state(),
            "train_seconds": train_seconds,
            "curve": self.curve,
        }
        atomic_torch_save(state, self.checkpoint_path, keep_previous=self.previous_checkpoint_path)

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        atomic_write_json(self.metrics_path, metrics)


def _reason(err: BaseException) -> str:
    """The first two lines of an error (torch's state-dict errors put the cause second)."""
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
    return " ".join(lines[:2])[:400] or type(err).__name__


def load_run_config(
    run_dir: str | Path, config_dir: str | Path | None = None, device: str | None = None
):
    """The :class:`~torchrl_jepa.experiment.config.RunConfig` of an existing run directory, from
    the run's own ``config.full.json`` (computing on ``device`` if given): the settings the run
    was made with, whatever the checkout's yaml says now.

    Directories written before ``config.full.json`` existed are rebuilt from the recipe's config
    (``recipes/config`` beside the package, or ``config_dir``) and the run's hydra overrides.
    """
    from torchrl_jepa.experiment.config import load_config

    run_dir = Path(run_dir)
    full = run_dir / "config.full.json"
    if full.exists():
        try:
            config = json.loads(full.read_text())
        except (OSError, ValueError) as err:
            raise RunDirConflict(f"{full} is not readable ({err})") from None
        if device is not None:
            config["device"] = device
        return load_config(config)
    return compat.load_hydra_run_config(run_dir, config_dir, device)
