"""``train.encoder_from``: a Sep run that starts from another finished run's encoder phase, so
that experiments on the predictor phase skip the E encoder steps they would repeat.

**Identity.** The source's encoder phase is this run's when their resolved configs agree on
every key that an encoder phase may read: all but the predictor's, planning's and evaluation's
(:func:`~torchrl_jepa.experiment.identity.encoder_phase_differences`, the keys of
:data:`~torchrl_jepa.experiment.identity.PREDICTOR_PHASE_KEYS`); a difference is refused, naming
each key with both values. A source that was itself started from another one is accepted: its
encoder phase is its own source's, loaded bit for bit after the same check on the same keys, so
its stored config holds that run's encoder settings.

**What is loaded.** From the source's ``checkpoints/last.pt`` (a finished training, read as data):
the encoder, the value distance (with the spatial model's head), the encoder phase's losses
(their target networks) and the global RNG state, all as the encoder phase left them (the
predictor phase freezes them and draws nothing from the global RNG). The trainer then stands at
step E, phase ``predictor``, with this run's predictor as built (the source's initial one under
the same seed and predictor settings) and the phase's fresh optimizer
(:meth:`~torchrl_jepa.training.WorldModelTrainer.start_after_encoder_phase`).

**Data.** The window sampler draws and discards the E batches of the encoder phase
(:meth:`~torchrl_jepa.training.WindowSampler.skip`), so its generator stands where the source's
stood at step E; a stream is positioned by the trainer's step. The predictor phase therefore
samples what a full run samples at steps E..: with the same settings, its predictor ends bit for
bit as the source's (tested).

**Resume.** The run checkpoints as any other; re-running it resumes from its own checkpoint, not
from the source again. The source is read and checked only when the run starts afresh (before the
run directory is claimed, :func:`needs_source`): a run that has its own checkpoint resumes, is
re-evaluated or reported without it, so the source may be moved or deleted once the run has
checkpointed. If the run's checkpoints turn out not to hold a training past step 0, the source is
opened then, by :func:`start_from_encoder`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_jepa.experiment.config import ConfigError, RunConfig
from torchrl_jepa.experiment.identity import encoder_phase_differences, result_config
from torchrl_jepa.experiment.run import (
    CheckpointError,
    RunDirConflict,
    load_checkpoint,
    read_full_config,
)
from torchrl_jepa.training import WorldModelTrainer

#: what a source's trainer state must hold
TRAINER_KEYS = ("approach", "encoder", "distance", "losses", "phase_steps", "phase_index",
                "step_in_phase", "torch_rng")  # fmt: skip


@dataclass(frozen=True)
class EncoderSource:
    """A finished run whose encoder phase a run starts from: its directory and its trainer's
    final state (:meth:`~torchrl_jepa.training.WorldModelTrainer.state_dict`, as data)."""

    path: Path
    trainer_state: dict[str, Any]

    @property
    def encoder_steps(self) -> int:
        """E: the steps of the source's encoder phase."""
        return int(self.trainer_state["phase_steps"][0])


def _error(path: Path, message: str) -> ConfigError:
    return ConfigError(f"train.encoder_from={str(path)!r}: {message}")


def needs_source(run: RunConfig, run_dir: str | Path, resume: bool, force: bool) -> bool:
    """Whether a run of ``train.encoder_from`` starts afresh in ``run_dir``, and so needs its
    source: no checkpoint of its own to resume (none, ``resume=false`` or ``force=true``)."""
    if run.train.encoder_from is None:
        return False
    checkpoints = Path(run_dir) / "checkpoints"
    own = any((checkpoints / name).exists() for name in ("last.pt", "prev.pt"))
    return not (resume and not force and own)


def open_encoder_source(run: RunConfig, config: dict[str, Any]) -> EncoderSource | None:
    """The source of ``train.encoder_from`` (None when it is null), checked: a finished run of
    another directory whose encoder phase is this run's (``config``: this run's resolved config,
    :func:`~torchrl_jepa.experiment.config.stored_config`).

    Raises:
        ConfigError: the source is this run's own directory, no run directory, a run whose
            encoder settings differ (each key with both values), or not a finished training.
    """
    if run.train.encoder_from is None:
        return None
    path = Path(run.train.encoder_from)
    if "run_dir" in config and path.resolve() == Path(config["run_dir"]).resolve():
        raise _error(path, "it is this run's own run_dir: name another run's directory")
    try:
        source_config = read_full_config(path)
    except RunDirConflict as err:
        raise _error(path, str(err)) from None
    differences = encoder_phase_differences(result_config(source_config), result_config(config))
    if differences:
        raise _error(
            path,
            "its encoder phase is not this run's; they differ in (source -> this run):\n  "
            + "\n  ".join(differences)
            + "\nonly the predictor's, planning's and evaluation's settings may differ",
        )
    return EncoderSource(path, _finished_trainer_state(path))


def _finished_trainer_state(path: Path) -> dict[str, Any]:
    """The trainer state of the run in ``path``'s ``checkpoints/last.pt``, a finished training."""
    checkpoint = path / "checkpoints" / "last.pt"
    if not checkpoint.exists():
        raise _error(path, f"{checkpoint} is missing: the source has not finished training")
    try:
        state = load_checkpoint(checkpoint)["trainer"]
    except CheckpointError as err:
        raise _error(path, str(err)) from None
    missing = sorted(set(TRAINER_KEYS) - state.keys())
    if missing:
        raise _error(path, f"{checkpoint} lacks {missing} (written by an older version)")
    done, phases = state["phase_index"], len(state["phase_steps"])
    if done < phases:
        step = sum(state["phase_steps"][:done]) + state["step_in_phase"]
        raise _error(
            path,
            f"{checkpoint} is not a finished training (step {step} of"
            f" {sum(state['phase_steps'])}): finish the source run first",
        )
    return state


def start_from_encoder(
    run: RunConfig, config: dict[str, Any], source: EncoderSource | None, trainer: WorldModelTrainer
) -> int:
    """Put a fresh ``trainer`` of a ``train.encoder_from`` run after its source's encoder phase
    and return the sampler's batches to skip (E); 0 without ``train.encoder_from``, or for a
    trainer resumed from its own run's checkpoint (past step 0: that run started from the
    source already). ``source`` None for a fresh trainer (its checkpoints held no training
    after all): the source is opened here (:func:`open_encoder_source`)."""
    if run.train.encoder_from is None or trainer.global_step > 0:
        return 0
    source = source or open_encoder_source(run, config)
    trainer.start_after_encoder_phase(source.trainer_state)
    print(
        f"starting at step {trainer.global_step}/{trainer.total_steps} after the encoder phase of"
        f" {source.path} (train.encoder_from)",
        flush=True,
    )
    return source.encoder_steps
