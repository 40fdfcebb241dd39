"""The paper's regressive baseline loss L_regressive (§3.1 "Baseline loss functions").

A regression loss "explicitly enforcing the distance between successive states to be 1". Alone it
is minimised by many degenerate embeddings, so the paper's "Regressive" approach pairs it with
L_VCReg (variance-covariance regularisation) on the same encoder.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn

from torchrl_jepa.objectives.common import WindowKeys, WindowLoss, check_reduction, reduce

__all__ = ["RegressiveLoss", "safe_norm"]


def safe_norm(x: torch.Tensor, dim: int = -1) -> torch.Tensor:
    """Euclidean norm over ``dim`` whose gradient is 0, not NaN, where the norm is exactly 0.

    "Double where": the square root only ever sees a positive argument (zeros are replaced by 1
    before ``sqrt`` and the result by 0 after), so unlike ``sqrt(x + eps)`` the value is exact.
    """
    sq = x.pow(2).sum(dim)
    nonzero = sq > 0
    return torch.where(nonzero, torch.where(nonzero, sq, torch.ones_like(sq)).sqrt(), 0.0)


class RegressiveLoss(WindowLoss):
    r"""Regress the one-step latent distance to a target: ``(||E(s_t) - E(s_{t+1})|| - d)^2``.

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    For a window batch ``[B, T+1]`` with latents ``z = E(s)``, the per-pair loss is

    .. math::

        \ell(b, t) = \left(\lVert z_{b,t} - z_{b,t+1} \rVert_2 - d\right)^2,
        \quad t = 0, \dots, T-1,

    with ``d = target_distance`` (1 in the paper, so that a distance counts time steps, as the
    value ``V(s, g) = -||E(s) - E(g)||`` of the reaching cost does). The norm is computed with
    :func:`safe_norm` (exact value, zero gradient instead of NaN at a zero difference, e.g. when two
    successive frames are identical). Successive frames of a window are assumed to belong to one
    trajectory, as :meth:`torchrl_jepa.data.OfflineDataset.replay_buffer` samples them. The loss
    math runs in float32 with autocast disabled.

    Alone the loss admits degenerate minima (e.g. a 1-D zig-zag), so the paper's "Regressive"
    approach trains it together with the VCReg loss on the same encoder.

    Args:
        encoder: state encoder ``E(pixels[, proprio]) -> z float [..., D]``, e.g.
            :class:`~torchrl_jepa.models.StateEncoder`, held through ``convert_to_functional``
            without target copy.
        target_distance: ``d > 0``, the wanted distance between successive latents.
            Defaults to ``1.0``.
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per-pair loss ``[B, T]``).

    Returns from ``forward(td)`` a TensorDict with ``batch_size=[]``:

    * ``loss_regressive``: the reduced loss;
    * ``one_step_distance``: mean ``||z_t - z_{t+1}||`` over ``(b, t)`` (detached).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_jepa.models.encoders import StateEncoder
        >>> from torchrl_jepa.objectives.regressive import RegressiveLoss
        >>> loss_fn = RegressiveLoss(StateEncoder.small(latent_dim=32))
        >>> td = TensorDict(
        ...     pixels=torch.randint(0, 256, (2, 5, 2, 64, 64), dtype=torch.uint8),
        ...     batch_size=[2, 5],
        ... )
        >>> out = loss_fn(td)
        >>> out["loss_regressive"].backward()
        >>> sorted(out.keys())
        ['loss_regressive', 'one_step_distance']
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Configurable tensordict keys (``loss.set_keys(name=key)``): those of
        :class:`~torchrl_jepa.objectives.common.WindowKeys` (``pixels``, ``proprio``, ``latent``).
        """

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_regressive", "one_step_distance"]

    encoder: nn.Module

    def __init__(
        self,
        encoder: nn.Module,
        *,
        target_distance: float = 1.0,
        reduction: str | None = None,
    ) -> None:
        target_distance = float(target_distance)
        if not (math.isfinite(target_distance) and target_distance > 0.0):
            raise ValueError(f"target_distance must be a finite number > 0, got {target_distance}")
        super().__init__()
        self._init_encoder(encoder, target=False)
        self.target_distance = target_distance
        self.reduction = check_reduction(reduction)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_regressive`` and ``one_step_distance`` on a ``[B, T+1]`` window."""
        self.check_window(tensordict)
        z = self.online_latents(tensordict)
        with torch.autocast(device_type=z.device.type, enabled=False):
            z = z.float()
            dist = safe_norm(z[:, 1:] - z[:, :-1])  # [B, T]
            loss = (dist - self.target_distance).pow(2)
        return TensorDict(
            {
                "loss_regressive": reduce(loss, self.reduction),
                "one_step_distance": dist.detach().mean(),
            },
            batch_size=[],
        )
