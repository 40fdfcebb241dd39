"""The training loop: :class:`WorldModelTrainer` runs an approach's phases one gradient step at
a time, and checkpoints everything needed to resume bit for bit."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import torch
from tensordict import TensorDictBase
from torch import nn
from tqdm.auto import tqdm

from torchrl_jepa.approaches import Approach, get_approach
from torchrl_jepa.device import autocast, module_device, to_device
from torchrl_jepa.training.config import TrainConfig
from torchrl_jepa.training.optim import make_optimizer
from torchrl_jepa.training.phases import Phase, build_phases, predictor_updates

DEFAULT_INPUT_KEYS = ("pixels", "velocity")  # frames, then proprioception (if the encoder has it)


class WorldModelTrainer:
    """Trains ``encoder``, ``predictor`` (and a learnable distance) with an approach's losses.

    Args:
        approach: an approach name of Table 1 or an :class:`Approach`.
        encoder: the state encoder, ``encoder(pixels[, proprio]) -> z [..., D]``.
        predictor: the predictor, ``predictor(z, a) -> z_next``.
        distance: the value distance of L_VF (ignored by approaches without it).
        config: the hyperparameters.
        planning_encoder: two-level approaches only: E_2, trained with the planning level's
            losses (L_VF) after the prediction space.
        latent_map: two-level approaches only: h, regressed from E(s) onto E_2(s) last.
        input_keys: the window keys the encoders read, in their argument order (default:
            ``("pixels",)``, plus ``"velocity"`` for an encoder with ``proprio_dim``; a task's
            :meth:`~torchrl_jepa.tasks.Task.encoder_inputs`).

    Example:
        >>> trainer = WorldModelTrainer("VF_quasi", encoder, predictor, IQE(), TrainConfig(steps=10))
        >>> trainer.fit(lambda: replay_buffer.sample())

    The window is encoded once per step (with gradient when the phase trains the encoder) and
    handed to every loss under the ``latent`` key; phases whose encoders are frozen
    (``latent_inputs``) also take windows of latents encoded once (what
    :class:`~torchrl_jepa.training.WindowSampler` samples there). The trainer computes where the
    encoder's parameters live (:attr:`device`): move the modules there first; batches (sampled
    on the CPU) are moved to it at each step.
    """

    def __init__(
        self,
        approach: str | Approach,
        encoder: nn.Module,
        predictor: nn.Module,
        distance: nn.Module | None = None,
        config: TrainConfig | None = None,
        planning_encoder: nn.Module | None = None,
        latent_map: nn.Module | None = None,
        input_keys: tuple[str, ...] | None = None,
    ):
        self.approach = get_approach(approach)
        self.input_keys = input_keys
        # the value loss's γ / τ resolved once (a recipe's config comes resolved already)
        self.config = (config or TrainConfig()).for_approach(self.approach)
        if self.approach.uses_value and distance is None:
            raise ValueError(f"approach {self.approach.name} needs a value distance module")
        if self.approach.two_level and (planning_encoder is None or latent_map is None):
            raise ValueError(
                f"approach {self.approach.name} needs a planning_encoder and a latent_map"
            )
        self.encoder, self.predictor, self.distance = encoder, predictor, distance
        self.planning_encoder, self.latent_map = planning_encoder, latent_map
        self.device = module_device(encoder)
        elsewhere = [
            name
            for name, module in self._named_modules()
            if any(p.device != self.device for p in module.parameters())
        ]
        if elsewhere:
            raise ValueError(
                f"the {', '.join(elsewhere)} must be on the encoder's device {self.device}: move"
                " every module with .to(device) before building the trainer"
            )
        self.phases = build_phases(
            self.approach, self.config, encoder, predictor, distance, planning_encoder, latent_map
        )
        self._compiled: dict[int, nn.Module] = {}
        self.phase_index = 0
        self.step_in_phase = 0
        self.history: list[dict[str, float]] = []
        self._start_phase()

    def _start_phase(self) -> None:
        if not self.done:
            self.optimizer, self.scheduler, self.updaters = make_optimizer(self.phase, self.config)
            self.grad_clip = self.config.optimizer_settings(self.phase.steps).grad_clip

    # ---------------------------------------------------------------- where training stands
    @property
    def phase(self) -> Phase:
        return self.phases[self.phase_index]

    @property
    def done(self) -> bool:
        return self.phase_index >= len(self.phases)

    @property
    def total_steps(self) -> int:
        return sum(p.steps for p in self.phases)

    @property
    def global_step(self) -> int:
        return sum(p.steps for p in self.phases[: self.phase_index]) + self.step_in_phase

    @property
    def predictor_steps(self) -> int:
        """P: the predictor updates of the run (``train.predictor_steps``, default ``steps``)."""
        return predictor_updates(self.config)

    @property
    def value_gamma(self) -> float | None:
        """γ of the value loss (None if the approach has none)."""
        return self.config.loss.value.gamma

    @property
    def updates(self) -> dict[str, int]:
        """Gradient updates of the encoder and of the predictor over the whole run (the budget
        that Table 2 holds equal across approaches). A Sep run started after another's encoder
        phase (:meth:`start_after_encoder_phase`) counts its E encoder updates too: they were
        made in that run."""
        counts = {"encoder": 0, "predictor": 0}
        for phase in self.phases:
            frozen = {id(p) for m in phase.frozen for p in m.parameters()}
            trained = {id(p) for loss in phase.losses.values() for p in loss.parameters()} - frozen
            for name, module in (("encoder", self.encoder), ("predictor", self.predictor)):
                if any(id(p) in trained for p in module.parameters()):
                    counts[name] += phase.steps
        return counts

    # ---------------------------------------------------------------- training
    def _encode(self, encoder: nn.Module, batch: TensorDictBase, grad: bool) -> torch.Tensor:
        keys = self.input_keys or DEFAULT_INPUT_KEYS[: 1 + bool(getattr(encoder, "proprio_dim", 0))]
        args = tuple(batch[key] for key in keys)
        if grad and self.config.compile:  # the same module and parameters, compiled once
            if id(encoder) not in self._compiled:
                self._compiled[id(encoder)] = torch.compile(encoder)
            encoder = self._compiled[id(encoder)]
        with torch.set_grad_enabled(grad):
            return encoder(*args)

    def _forward(self, phase: Phase, batch: TensorDictBase) -> dict[str, TensorDictBase]:
        """Every loss of the phase on one window batch (encoded once)."""
        td = batch.copy()
        if "latent" in batch.keys():
            if not phase.latent_inputs:
                raise ValueError(
                    f"phase {phase.name!r} trains from frames: a batch of precomputed "
                    "'latent' is only accepted by phases with latent_inputs (frozen encoder)"
                )
            missing = [k for k in phase.latent_encoders if k not in batch.keys()]
            if missing and "pixels" not in batch.keys():
                raise ValueError(
                    f"phase {phase.name!r} reads the precomputed latents"
                    f" {list(phase.latent_encoders)}; the batch lacks {missing}"
                )
        elif phase.encoder is not None:
            td.set("latent", self._encode(phase.encoder, batch, grad=phase.trains_encoder))
        return {name: loss(td) for name, loss in phase.losses.items()}

    def train_step(self, batch: TensorDictBase) -> dict[str, float]:
        """One gradient step of the current phase on a ``[B, T+1]`` window batch (of frames, or
        of precomputed latents under the keys of its :attr:`~Phase.latent_encoders` when the
        phase has ``latent_inputs``): sum the loss terms, read every metric in one host copy,
        backward, clip, step, update the targets."""
        if self.done:
            raise RuntimeError("training is finished")
        phase = self.phase
        for module in self._modules():
            module.train(all(module is not m for m in phase.frozen))
        with autocast(self.device, self.config.bf16):
            outputs = self._forward(phase, to_device(batch, self.device))
        owner = {
            k: name for name, out in outputs.items() for k in out.keys() if k.startswith("loss_")
        }
        terms = {k: outputs[name][k] for k, name in owner.items()}
        first, *rest = terms.values()
        total = sum(rest, first)
        scalars = {k: v.detach().float().reshape(()) for k, v in terms.items()}
        for name, out in outputs.items():  # the losses' diagnostics
            scalars.update({f"{name}/{k}": v.detach().float().mean() for k, v in out.items()
                            if not k.startswith("loss_")})  # fmt: skip
        scalars["loss"] = total.detach().float()
        # one device-to-host copy (one sync on CUDA), before the update: a non-finite loss
        # stops the run with the weights intact
        metrics = dict(zip(scalars, torch.stack(list(scalars.values())).tolist(), strict=True))
        for key, name in owner.items():
            if not math.isfinite(metrics[key]):
                raise FloatingPointError(
                    f"{key} of the {name} loss is {metrics[key]} at step {self.global_step}"
                    f" (phase {phase.name}); stopping"
                )
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        if self.grad_clip:
            params = self.optimizer.param_groups[0]["params"]
            metrics["grad_norm"] = torch.nn.utils.clip_grad_norm_(params, self.grad_clip).item()
        self.optimizer.step()
        self.scheduler.step()
        for updater in self.updaters:
            updater.step()
        metrics.update(
            lr=self.optimizer.param_groups[0]["lr"],
            step=self.global_step,  # this step's index
            phase=float(self.phase_index),
            phase_step=self.step_in_phase + 1,  # steps of the phase done with this one
        )
        self.step_in_phase += 1
        if self.step_in_phase >= phase.steps:
            self.phase_index += 1
            self.step_in_phase = 0
            self._start_phase()
        self.history.append(metrics)
        return metrics

    def fit(
        self,
        sample: Callable[[], TensorDictBase],
        progress: bool = True,
        on_step: Callable[[WorldModelTrainer, dict[str, float]], None] | None = None,
    ) -> list[dict[str, float]]:
        """Train until every phase is done (continuing from the current step after a resume)."""
        with tqdm(
            total=self.total_steps,
            initial=self.global_step,
            desc=f"train {self.approach.name}",
            disable=not progress,
        ) as bar:
            while not self.done:
                phase_name = self.phase.name
                metrics = self.train_step(sample())
                bar.set_postfix(phase=phase_name, loss=f"{metrics['loss']:.4g}", refresh=False)
                bar.update()
                if on_step is not None:
                    on_step(self, metrics)
        for module in self._modules():
            module.eval()
        return self.history

    def _modules(self) -> list[nn.Module]:
        extra = [m for m in (self.planning_encoder, self.latent_map) if m is not None]
        return [self.encoder, self.predictor, *extra]

    def _named_modules(self) -> list[tuple[str, nn.Module]]:
        names = ("predictor", "distance", "planning_encoder", "latent_map")
        return [(n, getattr(self, n)) for n in names if getattr(self, n) is not None]

    # ---------------------------------------------------------------- checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything to resume: models, every phase's losses (target params), optimizer,
        scheduler, position, history and the global torch RNG state."""
        return {
            "approach": self.approach.name,
            "config": self.config.to_dict(),
            "encoder": self.encoder.state_dict(),
            "predictor": self.predictor.state_dict(),
            "distance": None if self.distance is None else self.distance.state_dict(),
            "planning_encoder": _state(self.planning_encoder),
            "latent_map": _state(self.latent_map),
            "losses": [p.losses.state_dict() for p in self.phases],
            "phase_steps": [p.steps for p in self.phases],
            "phase_index": self.phase_index,
            "step_in_phase": self.step_in_phase,
            "optimizer": None if self.done else self.optimizer.state_dict(),
            "scheduler": None if self.done else self.scheduler.state_dict(),
            "history": list(self.history),
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(self.device)
            if self.device.type == "cuda"
            else None,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Resume from :meth:`state_dict`.

        Raises:
            ValueError: the state is of another approach or other phase lengths (it would
                resume at a wrong step, or as finished); RuntimeError: of other model shapes.
        """
        if state["approach"] != self.approach.name:
            raise ValueError(
                f"checkpoint is for approach {state['approach']!r}, not {self.approach.name!r}"
            )
        saved = state.get("config", {})
        differing = [
            f"train.{k} {saved[k]} (this run: {getattr(self.config, k)})"
            for k in ("steps", "predictor_steps")
            if k in saved and saved[k] != getattr(self.config, k)
        ]
        phases = [p.steps for p in self.phases]
        if not differing and state.get("phase_steps", phases) != phases:
            differing = [f"phase lengths {state['phase_steps']} (this run: {phases})"]
        if differing:
            raise ValueError(f"the checkpoint was written with {', '.join(differing)}")
        self.encoder.load_state_dict(state["encoder"])
        self.predictor.load_state_dict(state["predictor"])
        if self.distance is not None and state["distance"] is not None:
            self.distance.load_state_dict(state["distance"])
        for name in ("planning_encoder", "latent_map"):
            module = getattr(self, name)
            if module is not None and state.get(name) is not None:
                module.load_state_dict(state[name])
        self.phase_index, self.step_in_phase = state["phase_index"], state["step_in_phase"]
        self.history = list(state["history"])
        self._start_phase()  # before loading targets: SoftUpdate's constructor re-initialises them
        for phase, losses in zip(self.phases, state["losses"], strict=True):
            phase.losses.load_state_dict(losses)
        if not self.done:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scheduler.load_state_dict(state["scheduler"])
        self._set_rng(state)

    def start_after_encoder_phase(self, state: dict[str, Any]) -> None:
        """Continue a fresh Sep trainer from another run's encoder phase: load the encoder, the
        value distance and the encoder phase's losses (their target networks) from ``state``
        (that run's :meth:`state_dict`, written after its encoder phase), and the global RNG
        state; then stand at the start of the predictor phase (:attr:`global_step` E) with this
        trainer's predictor as built and the phase's new optimizer. The history holds this run's
        steps only (from E); :attr:`updates` still counts E encoder updates.

        The predictor phase changes none of what is loaded (it freezes the encoder and the
        distance, and draws nothing from the global RNG), so a state written at the end of that
        run serves as well as one of step E.

        Raises:
            ValueError: the approach is not Sep, this trainer has trained, or ``state`` is of
                another approach, another encoder phase length, or before its encoder phase's end.
        """
        if not self.approach.sep:
            raise ValueError(
                f"approach {self.approach.name} is not Sep: its encoder trains with the predictor"
            )
        if self.global_step or self.history:
            raise ValueError(
                f"the trainer is at step {self.global_step}: only a fresh one starts after"
                " another run's encoder phase"
            )
        if state["approach"] != self.approach.name:
            raise ValueError(
                f"the state is of approach {state['approach']!r}, not {self.approach.name!r}"
            )
        steps = self.phases[0].steps
        if state["phase_steps"][0] != steps:
            raise ValueError(
                f"the state's encoder phase has {state['phase_steps'][0]} steps, this run's"
                f" train.steps {steps}"
            )
        if state["phase_index"] < 1:
            raise ValueError(
                f"the state stops in its encoder phase (step {state['step_in_phase']} of {steps})"
            )
        self.encoder.load_state_dict(state["encoder"])
        if self.distance is not None and state["distance"] is not None:
            self.distance.load_state_dict(state["distance"])
        self.phase_index, self.step_in_phase, self.history = 1, 0, []
        self._start_phase()  # before loading targets: SoftUpdate's constructor re-initialises them
        self.phases[0].losses.load_state_dict(state["losses"][0])  # not [1]: the trained predictor
        self._set_rng(state)

    def _set_rng(self, state: dict[str, Any]) -> None:
        torch.set_rng_state(state["torch_rng"].cpu())
        if self.device.type == "cuda" and state.get("cuda_rng") is not None:
            torch.cuda.set_rng_state(state["cuda_rng"].cpu(), self.device)


def _state(module: nn.Module | None) -> dict | None:
    return None if module is None else module.state_dict()
