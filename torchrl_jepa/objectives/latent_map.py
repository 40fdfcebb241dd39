"""L_map: a learned map between two representation spaces (the ``two_level`` approach).

The appendix's "separate predictive and planning representations" rolls the predictor out in a
prediction space (encoder E_1) and pays the planning cost in a second space (encoder E_2, trained
with L_VF). A map ``h`` bridges them; it is regressed on the data with both encoders frozen::

    L_map = mean_{b,t} (1/D_2) || h(E_1(s_{b,t})) - E_2(s_{b,t}) ||^2

Both encoders being frozen, their latents may come precomputed (the trainer's map phase samples
windows of latents encoded once per dataset: E_1's under ``latent``, E_2's under
``planning_latent``); the loss then runs neither encoder.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_jepa.objectives.common import WindowKeys, WindowLoss, check_reduction, reduce

__all__ = ["LatentMapLoss"]


class LatentMapLoss(WindowLoss):
    """Regress ``h(E_1(s))`` onto ``E_2(s)`` with both encoders frozen (only ``h`` learns).

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    Args:
        source_encoder: E_1, the prediction-space encoder (its latents may come precomputed
            under the ``latent`` key, once set with ``set_keys(latent=...)``).
        target_encoder: E_2, the planning-space encoder (its latents may come precomputed
            under the ``planning_latent`` key, once set with ``set_keys(planning_latent=...)``).
        latent_map: h, ``[..., D_1] -> [..., D_2]``.
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per frame ``[B, T+1]``).

    Returns from ``forward(td)`` a TensorDict with ``batch_size=[]``: ``loss_map`` and
    ``map_r2`` (explained variance of E_2's latents, detached; 1 is a perfect map).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_jepa.models.encoders import StateEncoder
        >>> loss_fn = LatentMapLoss(
        ...     StateEncoder.small(latent_dim=32), StateEncoder.small(latent_dim=16),
        ...     torch.nn.Linear(32, 16),
        ... )
        >>> td = TensorDict(
        ...     pixels=torch.randint(0, 256, (2, 5, 2, 64, 64), dtype=torch.uint8),
        ...     batch_size=[2, 5],
        ... )
        >>> loss_fn(td)["loss_map"].backward()
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Configurable tensordict keys (``loss.set_keys(name=key)``): those of
        :class:`~torchrl_jepa.objectives.common.WindowKeys` (``pixels``, ``proprio``, ``latent``)
        and:

        Attributes:
            planning_latent (NestedKey, optional): the entry of E_2's precomputed latents
                ``[B, T+1, D_2]``, read instead of encoding ``pixels`` with E_2 where the
                window has it. Defaults to ``None``: always encode (as ``latent``, it is read
                only when asked for with ``set_keys(planning_latent=...)``).
        """

        planning_latent: NestedKey | None = None

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_map", "map_r2"]

    encoder: nn.Module

    def __init__(
        self,
        source_encoder: nn.Module,
        target_encoder: nn.Module,
        latent_map: nn.Module,
        *,
        reduction: str | None = None,
    ) -> None:
        super().__init__()
        self._init_encoder(source_encoder, target=False)
        self.planning_encoder = target_encoder
        self.latent_map = latent_map
        self.reduction = check_reduction(reduction)

    def planning_latents(self, tensordict: TensorDictBase) -> torch.Tensor:
        """E_2's latents ``[B, T+1, D_2]``: the precomputed ones if the ``planning_latent`` key
        is set and present, else E_2 on the frames (without gradient)."""
        key = self.tensor_keys.planning_latent
        z2 = None if key is None else tensordict.get(key, None)
        if z2 is not None:
            if z2.ndim != 3 or z2.shape[:2] != tensordict.shape:
                raise ValueError(
                    f"{key!r} must have shape [{tensordict.shape[0]}, {tensordict.shape[1]}, D_2],"
                    f" got {list(z2.shape)}"
                )
            return z2.detach()
        pixels = tensordict.get(self.tensor_keys.pixels, None)
        if pixels is None:
            raise KeyError(
                f"the window has no {self.tensor_keys.pixels!r} for the target encoder"
                + (f" and no {key!r}" if key is not None else "")
            )
        with torch.no_grad():
            if getattr(self.planning_encoder, "proprio_dim", 0) > 0:
                return self.planning_encoder(pixels, tensordict.get(self.tensor_keys.proprio))
            return self.planning_encoder(pixels)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_map`` on a ``[B, T+1]`` window."""
        self.check_window(tensordict, min_frames=1)
        with torch.no_grad():
            z1 = self.online_latents(tensordict)
            z2 = self.planning_latents(tensordict)
        pred = self.latent_map(z1.detach())
        if pred.shape != z2.shape:
            raise ValueError(
                f"latent_map output {list(pred.shape)} does not match the target encoder's "
                f"latents {list(z2.shape)}"
            )
        with torch.autocast(device_type=pred.device.type, enabled=False):
            err = (pred.float() - z2.float()).pow(2)  # [B, T+1, D_2]
            var = z2.float().reshape(-1, z2.shape[-1]).var(0, unbiased=False).mean()
            loss = err.mean(-1)
        return TensorDict(
            {
                "loss_map": reduce(loss, self.reduction),
                "map_r2": (1 - err.detach().mean() / var.clamp_min(1e-12)),
            },
            batch_size=[],
        )
