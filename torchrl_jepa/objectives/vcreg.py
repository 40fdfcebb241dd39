"""VCReg: the variance and covariance terms of VICReg, which keep JEPA latents from collapsing.

With online (non-stopped) prediction targets, L_pred alone is minimised by a constant encoder.
VCReg (Bardes et al., VICReg without its invariance term) prevents this by asking every latent
dimension to keep a standard deviation of at least 1 across samples and by decorrelating the
dimensions. The paper computes it along the batch dimension for Wall and along the batch and
time dimensions jointly for Maze (appendix "Experiment settings").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from torch import nn

from torchrl_jepa.objectives.common import WindowKeys, WindowLoss, check_reduction, reduce

__all__ = ["VCRegLoss", "temporal_terms", "vcreg_terms"]

OVER = ("batch", "batch_time")
COV_NORMALIZATIONS = ("dim", "dim_pairs")

#: PLDM's Wall coefficients (config ``wall seqlen17_3M``): std 3.0, cov 6.9238.
WALL_STD_COEFF = 3.0
WALL_COV_COEFF = 6.9238
#: PLDM's Wall coefficients of its terms over time (same config): std_t 0.24535, sim_t 0.74242.
WALL_STD_T_COEFF = 0.24535
WALL_SIM_T_COEFF = 0.74242


def temporal_terms(z: torch.Tensor, eps: float = 1e-4) -> tuple[torch.Tensor, torch.Tensor]:
    """PLDM's VCReg terms over time of latents ``z [B, T+1, D]`` (float32), as scalars:

    * ``std_t``: per window, the std over frames ``1..T`` of each dim, ``mean relu(1 - std)``
      over windows and dims (each window must move through latent space);
    * ``sim_t``: temporal smoothness, the mean squared step ``(z_{t+1} - z_t)^2`` over windows,
      steps and dims.
    """
    if z.ndim != 3 or z.shape[1] < 3:
        raise ValueError(f"the terms over time need latents [B, T+1 >= 3, D], got {list(z.shape)}")
    with torch.autocast(device_type=z.device.type, enabled=False):
        z = z.float()
        later = z[:, 1:]
        var = later.var(dim=1)  # [B, D], unbiased over the T frames
        std_t = torch.relu(1.0 - torch.sqrt(var + eps)).mean()
        sim_t = (z[:, 1:] - z[:, :-1]).pow(2).mean()
    return std_t, sim_t


def vcreg_terms(
    z: torch.Tensor,
    over: str = "batch",
    eps: float = 1e-4,
    cov_normalization: str = "dim_pairs",
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Unweighted VCReg terms of latents ``z [B, T+1, D]``, computed in float32.

    The statistics are taken over groups of samples: with ``over="batch"`` one group per time
    step (the ``B`` latents of frame ``t``), with ``over="batch_time"`` a single group of all
    ``B * (T+1)`` latents. For a group of ``n`` centred latents ``x [n, D]``:

    * ``std_d = sqrt(var_d + eps)`` with the unbiased variance, ``std = mean_d relu(1 - std_d)``;
    * ``C = x^T x / (n - 1)``, ``cov = sum_{i != j} C_ij^2 / D`` (``cov_normalization="dim"``,
      VICReg) or ``/ (D (D - 1))`` (``"dim_pairs"``, PLDM's ``adjust_cov``).

    Returns:
        ``(std_loss, cov_loss, std)``: ``[T+1]``, ``[T+1]`` and ``[T+1, D]`` for
        ``over="batch"``; ``[]``, ``[]`` and ``[D]`` for ``over="batch_time"``. ``std`` is the
        per-dim standard deviation without ``eps`` (detached).
    """
    if over not in OVER:
        raise ValueError(f"over must be one of {OVER}, got {over!r}")
    if cov_normalization not in COV_NORMALIZATIONS:
        raise ValueError(
            f"cov_normalization must be one of {COV_NORMALIZATIONS}, got {cov_normalization!r}"
        )
    if z.ndim != 3:
        raise ValueError(f"latents must have shape [B, T+1, D], got {list(z.shape)}")
    with torch.autocast(device_type=z.device.type, enabled=False):
        z = z.float()
        d = z.shape[-1]
        x = z.transpose(0, 1) if over == "batch" else z.reshape(1, -1, d)  # [G, n, D]
        n = x.shape[1]
        if n < 2:
            what = "batch size" if over == "batch" else "batch size x frames"
            raise ValueError(f"VCReg needs at least 2 samples per statistic, got {what} {n}")
        x = x - x.mean(dim=1, keepdim=True)
        var = x.pow(2).sum(dim=1) / (n - 1)  # [G, D]
        std_loss = torch.relu(1.0 - torch.sqrt(var + eps)).mean(-1)  # [G]
        cov = x.transpose(1, 2) @ x / (n - 1)  # [G, D, D]
        off_diag = cov.pow(2).sum((-2, -1)) - var.pow(2).sum(-1)  # diag(C) == var
        denom = d if cov_normalization == "dim" else d * (d - 1)
        cov_loss = off_diag / denom if denom > 0 else off_diag * 0.0
        std = var.detach().sqrt()
    if over == "batch_time":
        return std_loss[0], cov_loss[0], std[0]
    return std_loss, cov_loss, std


def _check_coeff(name: str, value: float) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    return value


class VCRegLoss(WindowLoss):
    r"""Variance-covariance regularisation (VCReg) of the encoder's latents.

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    .. math::

        \mathcal{L}_\text{std} = \lambda_\text{std}\,\frac1D \sum_d
            \max\!\big(0, 1 - \sqrt{\operatorname{Var}(z_{\cdot, d}) + \epsilon}\big), \qquad
        \mathcal{L}_\text{cov} = \lambda_\text{cov}\,\frac1D \sum_{i \neq j} C_{ij}^2,

    with the (unbiased) variance and covariance ``C`` taken along the batch per time step
    (``over="batch"``, Wall) or along batch and time jointly (``over="batch_time"``, Maze), and
    :math:`\epsilon = 10^{-4}`. Everything is computed in float32, outside autocast.

    With ``over="batch"`` every frame of the window is regularised and the per-frame terms are
    averaged over the ``T+1`` frames. PLDM applies the batch terms to frame 0 only; regularising
    all frames also covers the online targets ``z_1..z_T`` through which L_pred can collapse the
    encoder.

    Args:
        encoder (nn.Module): the state encoder (see
            :class:`~torchrl_jepa.objectives.JEPAPredictionLoss`); not needed when the window
            carries ``latent``, but always held so the loss reaches it.

    Keyword Args:
        std_coeff (float): weight of the variance hinge. Defaults to 3.0, PLDM's Wall value
            (``wall seqlen17_3M``; Maze uses 35.026).
        cov_coeff (float): weight of the covariance penalty. Defaults to 6.9238, PLDM's Wall
            value (Maze uses 11.925). PLDM normalises the covariance sum by ``D (D - 1)``, not
            ``D``: see ``cov_normalization``.
        over (str): ``"batch"`` (default, Wall) or ``"batch_time"`` (Maze).
        cov_normalization (str): ``"dim_pairs"`` (default): ``sum_{i != j} C_ij^2 / (D (D - 1))``
            as PLDM's ``adjust_cov``, which the default (PLDM) coefficients were tuned with;
            ``"dim"``: ``/ D`` as in VICReg (for ``D = 512``, 511x stronger).
        std_t_coeff (float): weight of PLDM's std over time (:func:`temporal_terms`); 0
            (default) leaves it out. PLDM's Wall value: ``WALL_STD_T_COEFF`` = 0.24535.
        sim_t_coeff (float): weight of PLDM's temporal smoothness; 0 (default) leaves it out.
            PLDM's Wall value: ``WALL_SIM_T_COEFF`` = 0.74242.
        reduction (str, optional): how the per-frame terms (``over="batch"``) are combined:
            ``"mean"`` (default) over frames, ``"sum"``, or ``"none"`` (shape ``[T+1]``). With
            ``over="batch_time"`` there is a single term and the three coincide.

    Returns a TensorDict with ``loss_vcreg_std`` and ``loss_vcreg_cov`` (each already multiplied
    by its coefficient; ``loss_vcreg_std_t`` and ``loss_vcreg_sim_t`` too when their
    coefficients are > 0) and the detached diagnostic ``latent_std`` (per-dim std, without
    ``eps``, along the same axes as the regulariser, averaged over dims and frames).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_jepa.models.encoders import StateEncoder
        >>> from torchrl_jepa.objectives.vcreg import VCRegLoss
        >>> loss = VCRegLoss(StateEncoder.small(), over="batch")
        >>> window = TensorDict(
        ...     pixels=torch.randint(0, 256, (4, 3, 2, 64, 64), dtype=torch.uint8),
        ...     batch_size=[4, 3],
        ... )
        >>> out = loss(window)
        >>> (out["loss_vcreg_std"] + out["loss_vcreg_cov"]).backward()
        >>> sorted(out.keys())
        ['latent_std', 'loss_vcreg_cov', 'loss_vcreg_std']
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Configurable tensordict keys (``loss.set_keys(name=key)``): those of
        :class:`~torchrl_jepa.objectives.common.WindowKeys` (``pixels``, ``proprio``, ``latent``).
        """

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_vcreg_std", "loss_vcreg_cov", "latent_std"]

    encoder: nn.Module
    encoder_params: TensorDictParams
    target_encoder_params: TensorDictParams

    #: ``eps`` added to the variance before the square root of the hinge.
    eps: float = 1e-4

    def __init__(
        self,
        encoder: nn.Module,
        *,
        std_coeff: float = WALL_STD_COEFF,
        cov_coeff: float = WALL_COV_COEFF,
        over: str = "batch",
        cov_normalization: str = "dim_pairs",
        std_t_coeff: float = 0.0,
        sim_t_coeff: float = 0.0,
        reduction: str | None = None,
    ) -> None:
        if over not in OVER:
            raise ValueError(f"over must be one of {OVER}, got {over!r}")
        if cov_normalization not in COV_NORMALIZATIONS:
            raise ValueError(
                f"cov_normalization must be one of {COV_NORMALIZATIONS}, got {cov_normalization!r}"
            )
        super().__init__()
        self._init_encoder(encoder, target=False)
        self.std_coeff = _check_coeff("std_coeff", std_coeff)
        self.cov_coeff = _check_coeff("cov_coeff", cov_coeff)
        self.std_t_coeff = _check_coeff("std_t_coeff", std_t_coeff)
        self.sim_t_coeff = _check_coeff("sim_t_coeff", sim_t_coeff)
        self.over = over
        self.cov_normalization = cov_normalization
        self.reduction = check_reduction(reduction)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_window(tensordict, min_frames=1)
        z = self.online_latents(tensordict)
        if z.ndim != 3 or z.shape[:2] != tensordict.shape:
            raise ValueError(
                f"latents must have shape [B, T+1, D] = {[*tensordict.shape, 'D']}, "
                f"got {list(z.shape)}"
            )
        std_loss, cov_loss, std = vcreg_terms(z, self.over, self.eps, self.cov_normalization)
        out = TensorDict(
            {
                "loss_vcreg_std": self.std_coeff * reduce(std_loss, self.reduction),
                "loss_vcreg_cov": self.cov_coeff * reduce(cov_loss, self.reduction),
                "latent_std": std.mean(),
            },
            batch_size=[],
        )
        if self.std_t_coeff > 0 or self.sim_t_coeff > 0:
            std_t, sim_t = temporal_terms(z, self.eps)
            if self.std_t_coeff > 0:
                out["loss_vcreg_std_t"] = self.std_t_coeff * std_t
            if self.sim_t_coeff > 0:
                out["loss_vcreg_sim_t"] = self.sim_t_coeff * sim_t
        self._clear_weakrefs(tensordict, out, "encoder_params")
        return out
