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
      run-files.json        # every file the run wrote (what ``resume=false`` may remove)

A run directory belongs to one configuration (its identity:
:func:`~torchrl_jepa.experiment.identity.result_config`): re-entering it with settings that
change results is refused, listing the differing keys, except that a change of evaluation
settings only (``identity.EVALUATION_KEYS``) re-evaluates the trained model from its checkpoint
(the earlier ``metrics.json`` joins ``metrics.previous.json``). A run that continues with other
values of ``identity.NOT_BIT_EXACT_KEYS`` (threads, compile, device) is warned about.
"""

from __future__ import annotations

import json
import time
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


# files a run writes under fixed names: ``resume=false`` discards them, and every file that
# ``run-files.json`` records (logs, wandb); anything else in the directory is left
RUN_FILES = (
    "metrics.json",
    "metrics.previous.json",
    "checkpoints/last.pt",
    "checkpoints/prev.pt",
    "plots/trajectories.png",
    "plots/value_landscape.png",
    "plots/training_curves.png",
    "plots/training_length_curve.png",
    "diagnosis/ladder.md",  # recipes/diagnose_planning.py, of the model being discarded
    "diagnosis/ladder.json",
    "diagnosis/ladder.png",
)
# where a run's loggers write files of names it does not choose (recorded as they appear)
OUTPUT_FOLDERS = ("logs", "wandb")
MANIFEST = "run-files.json"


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
        self.manifest_path = self.path / MANIFEST
        if self.path.exists() and not self.path.is_dir():
            raise RunDirConflict(
                f"run_dir {self.path} is a file, not a folder: pass another run_dir"
            )
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OSError(
                err.errno,
                f"cannot create the run directory {self.path}: {err.strerror or err}"
                " (pass run_dir=<a folder you can write>)",
            ) from None
        self._lock = DirectoryLock(self.path / ".lock", f"run directory {self.path}")
        self._lock.acquire()
        self._before: set[Path] = set()  # the output folders' files before this process wrote
        try:
            if config is not None:
                self._claim(config)
            (self.path / "checkpoints").mkdir(exist_ok=True)
            for leftover in (self.path / "checkpoints").glob(".*.tmp"):  # a write killed midway
                leftover.unlink(missing_ok=True)
            self._before = self._output_files() - self.written_files()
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
                if not isinstance(stored, dict) or not stored:
                    raise ValueError("not a JSON object" if stored else "empty")
            except (OSError, ValueError) as err:
                if not self._has_run():
                    return None  # nothing to protect: the new run's config replaces it
                if (full := self._full_config()) is not None:
                    return result_config(full)
                raise RunDirConflict(
                    f"{self.config_path} is not readable ({err}): the run in {self.path} cannot"
                    " be checked against this run's settings. Pass resume=false to discard"
                    f" that run and start over, or pass run_dir=<another directory>"
                ) from None
            return compat.resolved_value_settings(stored)
        if self._has_run() and (full := self._full_config()) is not None:
            return result_config(full)  # config.json lost: config.full.json says the same
        stored = compat.config_from_metrics(self.metrics_path)
        return None if stored is None else result_config(stored)

    def _full_config(self) -> dict[str, Any] | None:
        try:
            full = json.loads(self.full_config_path.read_text())
        except (OSError, ValueError):
            return None
        return full if isinstance(full, dict) and full else None

    def _claim(self, config: dict[str, Any]) -> None:
        """Check ``config`` against the directory's owner, then record it (``config.json``,
        ``config.full.json``) unless the process only reports a finished run of it."""
        identity = result_config(config)
        if not self.resume:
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

    # ---- the files the run wrote
    def _inside(self, rel: Any) -> Path | None:
        """``self.path / rel`` if ``rel`` names a file inside the directory, else None."""
        if (
            not isinstance(rel, str)
            or not rel
            or Path(rel).is_absolute()
            or ".." in Path(rel).parts
        ):
            return None
        path = self.path / rel
        root = self.path.resolve()
        return path if path.resolve().is_relative_to(root) and path.resolve() != root else None

    def written_files(self) -> set[Path]:
        """The files ``run-files.json`` records (this run's own; entries that point outside the
        directory are ignored)."""
        try:
            listed = json.loads(self.manifest_path.read_text())
        except (OSError, ValueError):
            return set()
        if not isinstance(listed, list):
            return set()
        return {p for p in map(self._inside, listed) if p is not None}

    def _output_files(self) -> set[Path]:
        return {
            f
            for folder in OUTPUT_FOLDERS
            for f in (self.path / folder).rglob("*")
            if f.is_file() and not f.is_symlink()
        }

    def record_outputs(self, *paths: Path) -> None:
        """Add ``paths`` and the files the run's loggers wrote since this process claimed the
        directory (:data:`OUTPUT_FOLDERS`) to ``run-files.json``."""
        written = self.written_files()
        new = {Path(p) for p in paths} | (self._output_files() - self._before)
        if new - written:
            listed = sorted({p.relative_to(self.path).as_posix() for p in written | new})
            atomic_write_bytes(self.manifest_path, json.dumps(listed, indent=1).encode())

    def _discard(self) -> None:
        """Remove the files of an earlier run (:data:`RUN_FILES` and what ``run-files.json``
        records), nothing else, and say what went; a directory holding no run is left as it
        is."""
        if not self._has_run():
            return
        files = {self.path / name for name in RUN_FILES} | self.written_files()
        files = sorted(f for f in files if f.is_file() or f.is_symlink())
        for file in files:
            file.unlink()
        for folder in sorted({f.parent for f in files}, key=lambda p: -len(p.parts)):
            while folder != self.path and folder.is_dir() and not any(folder.iterdir()):
                folder.rmdir()
                folder = folder.parent
        self.manifest_path.unlink(missing_ok=True)
        groups: dict[str, int] = {}
        for f in files:
            top = f.relative_to(self.path).parts
            key = top[0] + ("/" if len(top) > 1 else "")
            groups[key] = groups.get(key, 0) + 1
        what = ", ".join(
            k + (f" ({n} files)" if k.endswith("/") else "") for k, n in groups.items()
        )
        print(
            f"resume=false: discarded the earlier run in {self.path}: removed the {len(files)}"
            f" files it wrote ({what}); nothing else was touched"
        )

    def _re_evaluate(self, diffs: list[str]) -> None:
        checkpoints = [
            p for p in (self.checkpoint_path, self.previous_checkpoint_path) if p.exists()
        ]
        if not self.metrics_path.exists():  # interrupted: training has not finished
            print(
                f"{self.path}: the evaluation settings changed ({'; '.join(diffs)}); training"
                " resumes from its checkpoint, then the new settings evaluate it"
            )
            return
        if not checkpoints:
            raise RunDirConflict(
                f"{self.path} cannot be re-evaluated with {'; '.join(diffs)}: its checkpoints"
                " are gone, so its trained model is too (re-evaluating would train it again"
                " from scratch). Pass resume=false to train and evaluate it anew, or keep its"
                " evaluation settings to report it as it is"
            )
        try:
            earlier = json.loads(self.metrics_path.read_text())
        except (OSError, ValueError):
            earlier = None
        if not isinstance(earlier, dict):
            print(
                f"{self.metrics_path} is unreadable; re-evaluating {self.path} from its"
                f" checkpoint with {'; '.join(diffs)}"
            )
        else:
            print(
                f"re-evaluating {self.path} (training is kept): {'; '.join(diffs)}; the earlier"
                f" numbers join {self.previous_metrics_path.name}"
            )
            history = self.previous_metrics()
            history.append(earlier)
            atomic_write_bytes(self.previous_metrics_path, json.dumps(history, indent=2).encode())
        self.metrics_path.unlink()

    def previous_metrics(self) -> list[dict]:
        """The metrics of each earlier evaluation, oldest first (``metrics.previous.json``)."""
        if not self.previous_metrics_path.exists():
            return []
        try:
            history = json.loads(self.previous_metrics_path.read_text())
            if not isinstance(history, list) or not all(isinstance(m, dict) for m in history):
                raise ValueError("not a list of metrics")
            return history
        except (OSError, ValueError) as err:  # damaged: kept aside, never overwritten
            aside = self.path / f"metrics.previous.damaged-{time.strftime('%Y%m%d-%H%M%S')}.json"
            self.previous_metrics_path.rename(aside)
            warnings.warn(
                f"{self.previous_metrics_path} is damaged ({err}); it is kept as {aside.name}"
                " and a new history starts",
                stacklevel=3,
            )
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
                state = load_checkpoint(path)
                trainer.load_state_dict(state["trainer"])
                sampler_rng.set_state(state["sampler_rng"])
            except CheckpointError as err:
                errors.append((path, str(err).removeprefix(f"{path} ")))
                continue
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
        self.record_outputs(self.checkpoint_path)

    def write_metrics(self, metrics: dict[str, Any]) -> None:
        atomic_write_json(self.metrics_path, metrics)
        self.record_outputs(self.metrics_path)


CHECKPOINT_KEYS = ("trainer", "sampler_rng")


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """A recipe checkpoint (``checkpoints/last.pt``), loaded as data only: tensors, numbers,
    strings and containers (``torch.load(weights_only=True)``); a file that holds any other
    object, which unpickling would construct (and could run code with), is refused.

    Raises:
        CheckpointError: the file is missing, unreadable, holds other objects, or is not a
            checkpoint of the recipe (the message names the file).
    """
    import pickle

    path = Path(path)
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"{path} holds objects other than tensors and plain data, refused: a checkpoint of"
            f" this library never does, and loading one could run code ({_reason(err)[:160]})"
        ) from None
    except Exception as err:  # noqa: BLE001 - torch raises many kinds for a damaged file
        raise CheckpointError(
            f"{path} cannot be loaded ({type(err).__name__}: {_reason(err)})"
        ) from None
    if not isinstance(state, dict) or not set(CHECKPOINT_KEYS) <= state.keys():
        raise CheckpointError(f"{path} is not a checkpoint of this recipe")
    return state


def _reason(err: BaseException) -> str:
    """The first two lines of an error (torch's state-dict errors put the cause second)."""
    lines = [line.strip() for line in str(err).strip().splitlines() if line.strip()]
    return " ".join(lines[:2])[:400] or type(err).__name__


def read_full_config(run_dir: str | Path) -> dict[str, Any]:
    """The resolved config a run directory stores (``config.full.json``), as written.

    Raises:
        RunDirConflict: ``run_dir`` is no folder, or has no readable ``config.full.json``.
    """
    run_dir = Path(run_dir)
    full = run_dir / "config.full.json"
    if not run_dir.is_dir():
        raise RunDirConflict(f"{run_dir} is not a run directory (no such folder)")
    if not full.exists():
        raise RunDirConflict(
            f"{run_dir} is not a run directory of this library: it has no config.full.json"
        )
    try:
        config = json.loads(full.read_text())
        if not isinstance(config, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as err:
        raise RunDirConflict(f"{full} is not readable ({err})") from None
    return config


def load_run_config(run_dir: str | Path, device: str | None = None):
    """The :class:`~torchrl_jepa.experiment.config.RunConfig` of an existing run directory, from
    the run's own ``config.full.json`` (computing on ``device`` if given): the settings the run
    was made with, whatever the checkout's yaml says now.
    """
    from torchrl_jepa.experiment.config import load_config

    config = read_full_config(run_dir)
    if device is not None:
        config["device"] = device
    return load_config(compat.renamed_keys(config))  # a config of the keys before 2026-12
