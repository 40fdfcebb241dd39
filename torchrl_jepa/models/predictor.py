"""MLP predictor ``z_{t+1} = P(z_t, A(a_t))`` over the concatenation of latent and action.

The paper's predictor is an MLP over ``concat(z, A(a))`` with an identity action encoder ``A``
and 1.3M parameters. The default here is
``Linear(514, 1024)-LN-ReLU -> Linear(1024, 512)-LN-ReLU -> Linear(512, 512)``: 1,317,888
parameters. ``residual=True`` predicts the increment, ``z_{t+1} = z_t + mlp(...)``.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn

__all__ = ["Predictor", "predictor_module"]


def _last(t: torch.Tensor) -> str:
    return f"[..., {t.shape[-1]}]" if t.ndim >= 1 else "a 0-d tensor"


def check_action(z: torch.Tensor, action: torch.Tensor, action_dim: int) -> None:
    """Raise ``ValueError`` unless ``action`` is ``[..., action_dim]`` with ``z``'s leading dims
    (the check every predictor makes of its inputs)."""
    if action.ndim < 1 or action.shape[-1] != action_dim:
        raise ValueError(f"action must have shape [..., {action_dim}], got {_last(action)}")
    if z.shape[:-1] != action.shape[:-1]:
        raise ValueError(
            f"z and action must share leading dims, got z {list(z.shape)} "
            f"and action {list(action.shape)}"
        )


class Predictor(nn.Module):
    """Latent dynamics model ``P(z [..., D], a [..., A]) -> z_next [..., D]`` (float32).

    Args:
        latent_dim: size D of the representation.
        action_dim: size A of the raw action.
        hidden_dims: widths of the hidden layers, each followed by LayerNorm and ReLU.
        residual: predict ``z + mlp(z, A(a))`` instead of ``mlp(z, A(a))``.
        action_encoder: module mapping ``a [..., A]`` to ``[..., action_embed_dim]``; the
            identity (the paper's choice) when ``None``.
        action_embed_dim: output size of ``action_encoder``; read from its ``out_dim``
            attribute when omitted.

    Example:
        >>> pred = Predictor(latent_dim=512, action_dim=2)
        >>> z, a = torch.randn(8, 512), torch.randn(8, 16, 2)
        >>> pred(z, a[:, 0]).shape, pred.rollout(z, a).shape
        (torch.Size([8, 512]), torch.Size([8, 16, 512]))
    """

    def __init__(
        self,
        latent_dim: int = 512,
        action_dim: int = 2,
        hidden_dims: Sequence[int] = (1024, 512),
        residual: bool = False,
        action_encoder: nn.Module | None = None,
        action_embed_dim: int | None = None,
    ) -> None:
        super().__init__()
        if latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        hidden_dims = tuple(int(h) for h in hidden_dims)
        if any(h < 1 for h in hidden_dims):
            raise ValueError(f"hidden_dims must be positive, got {hidden_dims}")
        if action_encoder is None:
            action_encoder = nn.Identity()
            embed_dim = action_dim if action_embed_dim is None else action_embed_dim
            if embed_dim != action_dim:
                raise ValueError(
                    f"action_embed_dim must equal action_dim={action_dim} for the identity "
                    f"action encoder, got {action_embed_dim}"
                )
        else:
            embed_dim = action_embed_dim
            if embed_dim is None:
                embed_dim = getattr(action_encoder, "out_dim", None)
            if embed_dim is None:
                raise ValueError(
                    "action_embed_dim is required when action_encoder has no `out_dim` attribute"
                )
        self.latent_dim = latent_dim
        self.action_dim = action_dim
        self.action_embed_dim = int(embed_dim)
        self.hidden_dims = hidden_dims
        self.residual = residual
        self.action_encoder = action_encoder

        layers: list[nn.Module] = []
        cin = latent_dim + self.action_embed_dim
        for h in hidden_dims:
            layers += [nn.Linear(cin, h), nn.LayerNorm(h), nn.ReLU(inplace=True)]
            cin = h
        layers.append(nn.Linear(cin, latent_dim))
        self.mlp = nn.Sequential(*layers)

    def _check(self, z: torch.Tensor, action: torch.Tensor) -> None:
        if z.ndim < 1 or z.shape[-1] != self.latent_dim:
            raise ValueError(f"z must have shape [..., {self.latent_dim}], got {_last(z)}")
        check_action(z, action, self.action_dim)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One step: ``z [..., D]``, ``action [..., A]`` -> ``z_next float32 [..., D]``."""
        self._check(z, action)
        a = self.action_encoder(action)
        if a.shape[-1] != self.action_embed_dim:
            raise ValueError(
                f"action_encoder output must have shape [..., {self.action_embed_dim}], "
                f"got [..., {a.shape[-1]}]"
            )
        dtype = self.mlp[0].weight.dtype
        out = self.mlp(torch.cat([z.to(dtype), a.to(dtype)], dim=-1)).float()
        if self.residual:
            out = z.float() + out
        return out

    def rollout(self, z0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Open-loop rollout: ``z0 [..., D]``, ``actions [..., T, A]`` -> ``z_1..z_T [..., T, D]``."""
        if actions.ndim < 2:
            raise ValueError(
                f"actions must have shape [..., T, {self.action_dim}], got {list(actions.shape)}"
            )
        if z0.shape[:-1] != actions.shape[:-2]:
            raise ValueError(
                f"z0 [..., D] and actions [..., T, A] must share leading dims, got z0 "
                f"{list(z0.shape)} and actions {list(actions.shape)}"
            )
        z, preds = z0, []
        for t in range(actions.shape[-2]):
            z = self(z, actions[..., t, :])
            preds.append(z)
        if not preds:
            return z0.new_empty((*z0.shape[:-1], 0, self.latent_dim), dtype=torch.float32)
        return torch.stack(preds, dim=-2)


def predictor_module(
    predictor: Predictor,
    in_keys: Sequence = ("latent", "action"),
    out_key=("next", "latent"),
) -> TensorDictModule:
    """Wrap ``predictor`` as a ``TensorDictModule``: ``(latent, action) -> ("next", "latent")``."""
    in_keys = list(in_keys)
    if len(in_keys) != 2:
        raise ValueError(f"in_keys must be (latent_key, action_key), got {in_keys}")
    return TensorDictModule(predictor, in_keys=in_keys, out_keys=[out_key])
