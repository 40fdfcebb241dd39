"""The paper's contrastive baseline loss L_contrastive (§3.1 "Baseline loss functions").

Successive states of a training trajectory are positive pairs, random pairs of states from the
batch are negative pairs, and an InfoNCE objective pulls the former together and pushes the latter
apart in representation space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import nn

from torchrl_jepa.objectives.common import WindowKeys, WindowLoss, check_reduction, reduce

__all__ = ["ContrastiveLoss"]

SIMILARITIES = ("neg_sq_dist", "cosine")


class ContrastiveLoss(WindowLoss):
    r"""InfoNCE on successive states: ``s_{t+1}`` is the positive of ``s_t``, the batch gives negatives.

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    For a window batch ``[B, T+1]`` with latents ``z = E(s)`` every state ``s_{b,t}`` with ``t < T``
    is an anchor ``a``; its positive is its successor ``p = s_{b,t+1}`` in the same window, and its
    candidates ``C(a)`` are all ``B * (T+1)`` frames of the batch minus

    * the anchor itself and every frame holding the *same state* as the anchor,
    * every other copy of the positive's state (the positive is counted exactly once), and
    * with ``exclude_predecessor=True`` (default), every frame holding the anchor's predecessor
      ``s_{t-1}`` (same episode, step - 1),

    where "same state" means the same ``(episode, step)`` index, never float equality of pixels or
    latents (two windows drawn from one trajectory can overlap; a false negative identical to the
    anchor or the positive would be pushed away as hard as the positive is pulled in). All other
    frames, those of the anchor's own window included, are negatives: the paper contrasts
    successive states with random pairs of states.

    Why the predecessor is left out by default: both similarities are symmetric, so
    ``(s_{t-1}, s_t)`` is the positive pair of the anchor ``s_{t-1}``; also counting ``s_{t-1}`` as a
    negative of ``s_t`` pulls and pushes the same pair. The result is a space that is not shaped
    like a distance: on a 1-D chain of states, edges far from the end of the trajectories, pushed
    by more anchors, end up several times longer than the last ones (with
    ``exclude_predecessor=False`` one-step distances spread from 1 to 8 on a 10-state chain; with
    the default they stay within a factor of about 2). The loss of one anchor is

    .. math::

        \ell(a) = -\mathrm{sim}(z_a, z_p) / \tau
                  + \log \sum_{c \in C(a)} \exp(\mathrm{sim}(z_a, z_c) / \tau).

    Similarities (``similarity=``):

    * ``"neg_sq_dist"`` (default): ``-||z_a - z_c||^2``. Distance-based, so the learned space is
      shaped for the value ``V(s, g) = -||E(s) - E(g)||`` the planners read; the scale of the
      latents is free and set by the temperature.
    * ``"cosine"``: ``cos(z_a, z_c)``, the SimCLR/CPC choice; only directions are constrained.

    Everything after the encoder runs in float32 with autocast disabled; the latents are centred
    (on their detached batch mean) before the squared distances are expanded as
    ``|a|^2 + |c|^2 - 2 a.c``, which keeps that expansion precise when the latents are far from 0.

    Args:
        encoder: state encoder ``E(pixels[, proprio]) -> z float [..., D]``, e.g.
            :class:`~torchrl_jepa.models.StateEncoder`. Held through ``convert_to_functional`` (no
            target copy); its parameters are shared with other losses built on the same module.
        temperature: ``tau > 0`` dividing the similarities. Defaults to ``1.0``.
        similarity: ``"neg_sq_dist"`` (default) or ``"cosine"``.
        exclude_predecessor: leave the anchor's predecessor out of its negatives (see above).
            Defaults to ``True``.
        reduction: ``"mean"`` (default), ``"sum"`` or ``"none"`` (per-anchor loss ``[B, T]``) over
            the anchors.

    Returns from ``forward(td)`` a TensorDict with ``batch_size=[]``:

    * ``loss_contrastive``: the reduced InfoNCE loss;
    * ``positive_distance``: mean ``||z_a - z_p||`` over anchors (detached);
    * ``negative_distance``: mean ``||z_a - z_c||`` over the negatives ``c in C(a), c != p``
      (detached; NaN if the batch holds no negative at all);
    * ``accuracy``: fraction of anchors whose positive has a strictly higher similarity than all
      of their negatives.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_jepa.models.encoders import StateEncoder
        >>> from torchrl_jepa.objectives.contrastive import ContrastiveLoss
        >>> loss_fn = ContrastiveLoss(StateEncoder.small(latent_dim=32), temperature=0.5)
        >>> B, T1 = 2, 5
        >>> td = TensorDict(
        ...     pixels=torch.randint(0, 256, (B, T1, 2, 64, 64), dtype=torch.uint8),
        ...     episode=torch.arange(B).unsqueeze(1).expand(B, T1),
        ...     step=torch.arange(T1).expand(B, T1),
        ...     batch_size=[B, T1],
        ... )
        >>> out = loss_fn(td)
        >>> out["loss_contrastive"].backward()
        >>> sorted(out.keys())
        ['accuracy', 'loss_contrastive', 'negative_distance', 'positive_distance']
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Configurable tensordict keys (``loss.set_keys(name=key)``): those of
        :class:`~torchrl_jepa.objectives.common.WindowKeys` (``pixels``, ``proprio``, ``latent``), and

        Attributes:
            episode (NestedKey): long trajectory index ``[B, T+1]``. Defaults to ``"episode"``.
            step (NestedKey): long time index within the trajectory ``[B, T+1]``.
                Defaults to ``"step"``.
        """

        episode: NestedKey = "episode"
        step: NestedKey = "step"

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = ["loss_contrastive", "positive_distance", "negative_distance", "accuracy"]

    encoder: nn.Module

    def __init__(
        self,
        encoder: nn.Module,
        *,
        temperature: float = 1.0,
        similarity: str = "neg_sq_dist",
        exclude_predecessor: bool = True,
        reduction: str | None = None,
    ) -> None:
        temperature = float(temperature)
        if not (math.isfinite(temperature) and temperature > 0.0):
            raise ValueError(f"temperature must be a finite number > 0, got {temperature}")
        if similarity not in SIMILARITIES:
            raise ValueError(f"similarity must be one of {SIMILARITIES}, got {similarity!r}")
        super().__init__()
        self._init_encoder(encoder, target=False)
        self.temperature = temperature
        self.similarity = similarity
        self.exclude_predecessor = bool(exclude_predecessor)
        self.reduction = check_reduction(reduction)

    @property
    def in_keys(self) -> list[NestedKey]:
        """Keys read from the window (``latent`` may replace ``pixels`` and ``proprio``)."""
        return [*super().in_keys, self.tensor_keys.episode, self.tensor_keys.step]

    def _state_index(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """``(episode, step)`` long [B, T+1], checked to describe one trajectory per window."""
        out = []
        for name in ("episode", "step"):
            key = getattr(self.tensor_keys, name)
            value = td.get(key, None)
            if value is None:
                raise KeyError(
                    f"ContrastiveLoss needs the {name} index {key!r} [B, T+1] to tell identical "
                    f"states apart; the window has keys {sorted(map(str, td.keys()))}"
                )
            if value.shape[:2] != td.shape or value[0, 0].numel() != 1:
                raise ValueError(
                    f"{key!r} must have shape {list(td.shape)} (or [..., 1]), got {list(value.shape)}"
                )
            out.append(value.reshape(td.shape))
        episode, step = out
        if (episode[:, 1:] != episode[:, :-1]).any():
            raise ValueError(
                f"every window must lie in one trajectory ({self.tensor_keys.episode!r} constant "
                "along dim 1): the successor of a state is its positive"
            )
        return episode, step

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_contrastive`` and its diagnostics on a ``[B, T+1]`` window."""
        self.check_window(tensordict)
        episode, step = self._state_index(tensordict)
        z = self.online_latents(tensordict)
        B, T1, _ = z.shape
        with torch.autocast(device_type=z.device.type, enabled=False):
            z = z.float().reshape(B * T1, -1)
            # Anchors: every frame with a successor in its window; positives: those successors.
            anchor = torch.arange(B * T1, device=z.device).reshape(B, T1)[:, :-1].reshape(-1)
            positive = anchor + 1

            # Squared distances anchor x all frames [M, N], on centred latents for precision.
            zc = z - z.detach().mean(0)
            sq = zc.pow(2).sum(-1)
            sq_dist = (sq[anchor, None] + sq[None, :] - 2.0 * zc[anchor] @ zc.T).clamp_min(0.0)
            if self.similarity == "neg_sq_dist":
                logits = -sq_dist / self.temperature
            else:
                zn = nn.functional.normalize(z, dim=-1, eps=1e-8)
                logits = (zn[anchor] @ zn.T) / self.temperature

            # Exclusions by (episode, step): the anchor's state, other copies of the positive
            # and, optionally, the anchor's predecessor.
            episode, step = episode.reshape(-1), step.reshape(-1)

            def holds(rows: torch.Tensor, offset: int = 0) -> torch.Tensor:
                """[M, N]: frame n holds the state ``offset`` steps after frame ``rows[m]``."""
                same_episode = episode[rows, None] == episode[None, :]
                return same_episode & (step[rows, None] + offset == step[None, :])

            is_positive = torch.zeros_like(logits, dtype=torch.bool)
            is_positive[torch.arange(anchor.numel(), device=z.device), positive] = True
            excluded = holds(anchor) | holds(positive)
            if self.exclude_predecessor:
                excluded |= holds(anchor, -1)
            excluded &= ~is_positive
            logits = logits.masked_fill(excluded, -math.inf)

            positive_logit = logits.gather(1, positive[:, None]).squeeze(1)
            loss = (torch.logsumexp(logits, dim=-1) - positive_logit).reshape(B, T1 - 1)

            with torch.no_grad():
                dist = sq_dist.detach().sqrt()
                negative = ~(excluded | is_positive)
                hardest = logits.detach().masked_fill(~negative, -math.inf).amax(-1)
                accuracy = (positive_logit.detach() > hardest).float().mean()
                positive_distance = dist.gather(1, positive[:, None]).mean()
                negative_distance = dist[negative].mean()  # NaN when there is no negative

        return TensorDict(
            {
                "loss_contrastive": reduce(loss, self.reduction),
                "positive_distance": positive_distance,
                "negative_distance": negative_distance,
                "accuracy": accuracy,
            },
            batch_size=[],
        )
