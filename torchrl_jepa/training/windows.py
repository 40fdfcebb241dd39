"""The window sampler of :meth:`~torchrl_jepa.training.WorldModelTrainer.fit`: frames, or the
frozen encoders' latents, from an offline dataset's replay buffers."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDictBase

from torchrl_jepa.data.dataset import OfflineDataset

if TYPE_CHECKING:
    from torchrl_jepa.training import WorldModelTrainer


class WindowSampler:
    """``sample()`` for :meth:`WorldModelTrainer.fit`: windows of frames from ``dataset``, or,
    in phases with ``latent_inputs``, windows of latents encoded once by the frozen encoders
    (the phase's :attr:`~torchrl_jepa.training.Phase.latent_encoders`, each under its key: the
    Sep and joint predictor phases read ``latent``, two-level's map phase ``latent`` and
    ``planning_latent``).

    The latents are computed when such a phase is first sampled (also after a resume) with the
    trainer's encoders as they are then, in one pass over the frames; both replay buffers share
    ``generator``, so the windows are those the frame buffer would have drawn.

    A dataset with an ``advance(step)`` method (a :class:`~torchrl_jepa.data.TrajectoryStream`)
    is moved to the trainer's step before every batch (and, when built, to the step the trainer
    resumes at); its latent view (``encode_latents``) encodes only the chunks that arrive.

    Args:
        trainer: the trainer whose current phase decides.
        dataset: the offline trajectories.
        batch_size, slice_len: windows per batch and frames per window.
        generator: the sampling generator (its state is what a checkpoint stores).
        bf16: encode under bf16 autocast.
        progress: show the encoding progress.
        layout_key: the data's layout key (the task's), for
            ``train.loss.value.random_goals=layout``.
        step_weights: ``f(window [B, T+1]) -> float [B, T+1]``, set as every window's
            ``step_weight`` (L_pred's weights, ``train.loss.prediction.wall_weight``); None: none.
    """

    def __init__(
        self,
        trainer: WorldModelTrainer,
        dataset: OfflineDataset,
        batch_size: int,
        slice_len: int = 17,
        generator: torch.Generator | None = None,
        bf16: bool = False,
        progress: bool = True,
        layout_key: str | None = None,
        step_weights: Callable[[TensorDictBase], torch.Tensor] | None = None,
    ) -> None:
        self.trainer, self.dataset = trainer, dataset
        self.batch_size, self.slice_len, self.generator = batch_size, slice_len, generator
        self.bf16, self.progress = bf16, progress
        self.step_weights = step_weights
        config = trainer.config.loss.value
        if config.goals == "trajectory" and trainer.value_gamma is None:
            raise ValueError(
                f"train.loss.value.goals='trajectory' relabels the goals of the value loss, but"
                f" {trainer.approach.name} has none"
            )
        self.streaming = callable(getattr(dataset, "advance", None))
        if self.streaming:  # where the trainer stands (a finished one: its last step)
            dataset.advance(self._step())
        self.frames = dataset.replay_buffer(batch_size, slice_len, generator=generator)
        if config.random_goals == "layout" and layout_key is None:
            raise ValueError(
                "train.loss.value.random_goals='layout' draws goals from the state's layout,"
                " but the task names no layout key (Task.layout_key)"
            )
        if config.goals == "trajectory":
            self.frames.append_transform(
                dataset.trajectory_goals(
                    trainer.value_gamma,
                    config.p_trajgoal,
                    config.p_futuregoal,
                    generator,
                    keys=trainer.input_keys,
                    layout_key=layout_key if config.random_goals == "layout" else None,
                )  # fmt: skip
            )
        self.latents = None  # the latent replay buffer of the current frozen-encoder phase
        self._latent_phase = None
        self._encoded = None  # the dataset encoded for that phase
        self.encode_seconds = 0.0  # one-off: encoding the dataset for frozen-encoder phases

    def skip(self, steps: int) -> None:
        """Draw and discard the frame windows of ``steps`` steps, as the first ``steps`` steps of
        a run (a frame phase: Sep's encoder phase) drew them, so that the generator stands where
        that run's stood after them: a run that starts after another's encoder phase
        (``train.encoder_from``) skips its E steps. The draws of a batch (windows and goals)
        depend on the trajectory boundaries and the batch's shape, not on the frames, so a
        stream is not moved back to the steps skipped."""
        if steps < 0:
            raise ValueError(f"steps must be >= 0, got {steps}")
        for _ in range(steps):
            self.frames.sample()

    def _step(self) -> int:
        return min(self.trainer.global_step, max(self.trainer.total_steps - 1, 0))

    def __call__(self) -> TensorDictBase:
        window = self._sample()
        if self.step_weights is not None:
            window.set("step_weight", self.step_weights(window))
        return window

    def _sample(self) -> TensorDictBase:
        phase = self.trainer.phase
        if self.streaming:  # new chunks, where a refresh is due
            self.dataset.advance(self._step())
        if not phase.latent_inputs:
            return self.frames.sample()
        if self._latent_phase is not phase:
            tic = time.perf_counter()
            keys = self.trainer.input_keys  # the task's encoder inputs (None: the defaults)
            proprio = {"proprio_key": keys[1]} if keys and len(keys) > 1 else {}
            encoded = self.dataset.encode_latents(
                phase.latent_encoders, bf16=self.bf16, progress=self.progress, **proprio
            )
            self.encode_seconds += time.perf_counter() - tic
            self.latents = encoded.replay_buffer(
                self.batch_size, self.slice_len, generator=self.generator
            )
            self._latent_phase, self._encoded = phase, encoded
        elif self.streaming:  # encode the chunks that arrive, only those
            tic = time.perf_counter()
            self._encoded.advance(self._step())
            self.encode_seconds += time.perf_counter() - tic
        return self.latents.sample()
