"""What the encoder losses share: window validation and (target) encoding of a window.

Every loss of :mod:`torchrl_jepa.objectives` reads TensorDict windows ``[B, T+1]`` sampled by
:meth:`torchrl_jepa.data.OfflineDataset.replay_buffer`:

* ``pixels``: uint8 [B, T+1, C, H, W]; ``action``: float [B, T+1, A] (``action[:, t]`` leads from
  frame ``t`` to ``t+1``); ``episode``, ``step``: long [B, T+1]; optionally ``velocity`` (Maze);
* precomputed online latents float [B, T+1, D] (with gradient), read only when asked for with
  ``loss.set_keys(latent="latent")`` (never because an entry happens to have that name). When
  several losses share one encoder (the joint approaches), the trainer encodes a window once,
  stores it under ``latent`` and sets that key on every loss.

Windows are ``[B, T+1]``: a batch of a TorchRL ``SliceSampler`` is flat ``[B * (T+1)]``; reshape it
with ``batch.reshape(-1, slice_len)`` (or sample with ``OfflineDataset.replay_buffer``, which does).

The encoder is held through ``convert_to_functional`` so ``encoder_params`` are the very
``nn.Parameter`` objects of the module (shared between losses built on the same encoder), and
``target_encoder_params`` are the EMA copies moved by :class:`torchrl.objectives.SoftUpdate`.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictParams
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import LossModule

REDUCTIONS = ("mean", "sum", "none")


def check_open_unit(name: str, value: float) -> float:
    """Return ``value`` if it lies in (0, 1), else raise a ``ValueError`` naming ``name``."""
    if not 0.0 < float(value) < 1.0:
        raise ValueError(f"{name} must lie in (0, 1), got {value}")
    return float(value)


def check_reduction(reduction: str | None) -> str:
    reduction = "mean" if reduction is None else reduction
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
    return reduction


def reduce(loss: torch.Tensor, reduction: str) -> torch.Tensor:
    """Reduce a per-sample loss ``[B, ...]`` to a scalar (or keep it for ``"none"``)."""
    if reduction == "mean":
        return loss.mean()
    if reduction == "sum":
        return loss.sum()
    return loss


@dataclass
class WindowKeys:
    """The tensordict keys every window loss reads (``loss.set_keys(name=key)``); each loss's
    ``_AcceptedKeys`` extends it with its own.

    Attributes:
        pixels (NestedKey): uint8 (or float in [0, 255]) frames ``[B, T+1, C, H, W]``, the
            encoder input. Defaults to ``"pixels"``.
        proprio (NestedKey): proprioceptive input ``[B, T+1, P]``, read only when the encoder has
            ``proprio_dim > 0`` (the Maze velocity). Defaults to ``"velocity"``.
        latent (NestedKey, optional): the entry of precomputed online latents ``[B, T+1, D]``
            (with gradient), used instead of encoding ``pixels``. Defaults to ``None``: the loss
            always encodes ``pixels``; ``set_keys(latent="latent")`` reads that entry instead.
    """

    pixels: NestedKey = "pixels"
    proprio: NestedKey = "velocity"
    latent: NestedKey | None = None


class FunctionEncoder(nn.Module):
    """A plain function ``encoder(pixels[, proprio]) -> latents`` as a module without
    parameters (a fixed encoder: nothing of it trains)."""

    def __init__(self, fn) -> None:
        super().__init__()
        self.fn = fn

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        return self.fn(*inputs)


class WindowLoss(LossModule):
    """Base of the losses that encode ``[B, T+1]`` windows with a (possibly shared) encoder.

    Subclasses call :meth:`_init_encoder` and read latents with :meth:`online_latents` /
    :meth:`target_latents`. Their ``_AcceptedKeys`` extend :class:`WindowKeys`.
    """

    encoder: nn.Module
    encoder_params: TensorDictParams
    target_encoder_params: TensorDictParams

    def _init_encoder(self, encoder: nn.Module, target: bool) -> None:
        if not isinstance(encoder, nn.Module):
            if not callable(encoder):
                raise TypeError(
                    f"encoder must be an nn.Module or a function of the frames, got"
                    f" {type(encoder).__name__}"
                )
            encoder = FunctionEncoder(encoder)  # fixed: it has no parameters to train
        self.convert_to_functional(encoder, "encoder", create_target_params=target)
        self.has_target = target

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    @property
    def uses_proprio(self) -> bool:
        return getattr(self.encoder, "proprio_dim", 0) > 0

    @property
    def in_keys(self) -> list:
        """Keys read from the window: the frames and, if the encoder takes it, the proprioception
        (a precomputed ``latent`` may replace both); subclasses append their own."""
        keys = [self.tensor_keys.pixels]
        if self.uses_proprio:
            keys.append(self.tensor_keys.proprio)
        return keys

    #: Check float inputs for NaN / inf (a host sync per batch; skipped under ``torch.compile``).
    #: Set ``loss.check_inputs = False`` to drop it, e.g. under ``torch.vmap`` or on a GPU.
    check_inputs: bool = True

    def _checking(self) -> bool:
        return self.check_inputs and not torch.compiler.is_compiling()

    def _given_latents(self, td: TensorDictBase) -> torch.Tensor | None:
        key = self.tensor_keys.latent
        return None if key is None else td.get(key, None)

    def check_window(self, td: TensorDictBase, min_frames: int = 2) -> None:
        """Raise a clear error unless ``td`` is a ``[B, T+1]`` window with ``T+1 >= min_frames``."""
        if td.batch_dims != 2:
            flat = (
                " (a flat SliceSampler batch: reshape it with batch.reshape(-1, slice_len))"
                if td.batch_dims == 1
                else ""
            )
            raise ValueError(
                f"expected a [B, T+1] window TensorDict, got batch_size {list(td.batch_size)}{flat}"
            )
        if td.shape[1] < min_frames:
            raise ValueError(f"windows must have at least {min_frames} frames, got {td.shape[1]}")
        if td.shape[0] < 1:
            raise ValueError(
                f"{type(self).__name__} needs at least one window, got an empty batch"
                f" {list(td.batch_size)}"
            )
        pixels = td.get(self.tensor_keys.pixels, None)
        if pixels is None and self._given_latents(td) is None:
            latent = self.tensor_keys.latent
            raise KeyError(
                f"the window has no {self.tensor_keys.pixels!r} entry"
                + (
                    f" and no {latent!r}"
                    if latent is not None
                    else " (precomputed latents are read only after loss.set_keys(latent=...))"
                )
            )
        if (
            pixels is not None
            and pixels.is_floating_point()
            and self._checking()
            and not torch.isfinite(pixels).all()
        ):
            raise ValueError(f"{self.tensor_keys.pixels!r} contains NaN or inf")

    def _encode(self, td: TensorDictBase, params: TensorDictParams) -> torch.Tensor:
        pixels = td.get(self.tensor_keys.pixels)
        proprio = td.get(self.tensor_keys.proprio) if self.uses_proprio else None
        with params.to_module(self.encoder):
            return self.encoder(pixels, proprio) if proprio is not None else self.encoder(pixels)

    def online_latents(self, td: TensorDictBase) -> torch.Tensor:
        """float [B, T+1, D]: the precomputed latents if the ``latent`` key is set and present,
        else the online encoder's output."""
        z = self._given_latents(td)
        if z is None:
            z = self._encode(td, self.encoder_params)
        key = self.tensor_keys.latent
        if z.ndim != 3 or z.shape[:2] != td.shape:
            raise ValueError(
                f"latents ({key!r} or the encoder output) must have shape [{td.shape[0]}, {td.shape[1]}, D], "
                f"got {list(z.shape)}"
            )
        if not z.is_floating_point():
            raise TypeError(
                f"latents ({key!r} or the encoder output) must be floating point, got {z.dtype}"
            )
        return z

    @torch.no_grad()
    def target_latents(self, td: TensorDictBase) -> torch.Tensor:
        """float [B, T+1, D] from the EMA target encoder, without gradient."""
        if not self.has_target:
            raise RuntimeError(f"{type(self).__name__} was built without target parameters")
        return self._encode(td, self.target_encoder_params)
