"""PLDM's inverse-dynamics term: predict the action ``a_t`` from ``(E(s_t), E(s_{t+1}))``.

An encoder that must let a head recover the action between two frames has to encode what the
action changed, the agent's position, which a batch-variance regulariser alone does not ask for
(with a layout per trajectory, VCReg's variance is met by encoding the layout). PLDM's Wall
config weighs it 1.072 beside VCReg (``wall seqlen17_3M``).

PLDM's head lives in the objective and is never given to the optimiser, so it stays at its
random initialisation and acts as a fixed random readout that shapes the encoder;
``train_head=False`` (the default here) reproduces that, ``train_head=True`` trains it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_jepa.objectives.common import WindowKeys, WindowLoss

__all__ = ["InverseDynamicsLoss", "WALL_IDM_COEFF"]

#: PLDM's Wall weight of the inverse-dynamics term (``wall seqlen17_3M``).
WALL_IDM_COEFF = 1.072


class InverseDynamicsLoss(WindowLoss):
    r"""``coeff * mean_t ||h([z_t, z_{t+1}]) - a_t / action_scale||^2`` on ``[B, T+1]`` windows.

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    ``h`` is an MLP ``2D -> hidden -> A`` (PLDM's Wall head: 1024 -> 512 -> 2); the latents are
    the online ones (``latent`` if the window carries it, else encoded from ``pixels``), so the
    gradient reaches the encoder. ``action[:, t]`` leads from frame ``t`` to ``t+1``; the last
    frame's action is not used.

    Args:
        encoder: the state encoder.
        latent_dim: D.
        action_dim: A (2).

    Keyword Args:
        coeff: the weight (PLDM's Wall value by default).
        hidden: the head's hidden width.
        action_scale: actions are divided by it (PLDM normalises them; e.g. the action bound).
        train_head: optimise the head (False: a fixed random head, as in PLDM).

    Returns a TensorDict with ``loss_idm`` (weighted) and the detached ``idm_mse`` (unweighted).
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Keys (``loss.set_keys``): the window keys of :class:`WindowKeys`, and

        Attributes:
            action (NestedKey): actions ``[B, T+1, A]``. Defaults to ``"action"``.
        """

        action: NestedKey = "action"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_idm", "idm_mse"]

    def __init__(
        self,
        encoder: nn.Module,
        latent_dim: int,
        action_dim: int = 2,
        *,
        coeff: float = WALL_IDM_COEFF,
        hidden: int = 512,
        action_scale: float = 1.0,
        train_head: bool = False,
    ) -> None:
        if not coeff >= 0:
            raise ValueError(f"coeff must be >= 0, got {coeff}")
        if not action_scale > 0:
            raise ValueError(f"action_scale must be > 0, got {action_scale}")
        super().__init__()
        self._init_encoder(encoder, target=False)
        self.head = nn.Sequential(
            nn.Linear(2 * latent_dim, hidden), nn.ReLU(), nn.Linear(hidden, action_dim)
        )
        self.head.requires_grad_(bool(train_head))
        self.coeff, self.action_scale = float(coeff), float(action_scale)

    @property
    def in_keys(self) -> list:
        return [*super().in_keys, self.tensor_keys.action]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_window(tensordict, min_frames=2)
        action = tensordict.get(self.tensor_keys.action, None)
        if action is None:
            raise KeyError(f"{type(self).__name__} needs the actions {self.tensor_keys.action!r}")
        z = self.online_latents(tensordict)
        pairs = torch.cat([z[:, :-1], z[:, 1:]], dim=-1)
        with torch.autocast(device_type=z.device.type, enabled=False):
            predicted = self.head(pairs.float())
            target = action[:, :-1].float() / self.action_scale
            if predicted.shape != target.shape:
                raise ValueError(
                    f"actions must have shape [B, T+1, {predicted.shape[-1]}], got {list(action.shape)}"
                )
            mse = (predicted - target).pow(2).sum(-1).mean()
        out = TensorDict({"loss_idm": self.coeff * mse, "idm_mse": mse.detach()}, batch_size=[])
        self._clear_weakrefs(tensordict, out, "encoder_params")
        return out
