"""JEPA prediction loss L_pred: roll the predictor in latent space and match the encoded frames.

For a window ``[B, T+1]`` the encoder gives ``z_0..z_T``; the predictor, started from ``z_0``,
consumes ``a_0..a_{T-1}`` open-loop and its predictions ``ẑ_1..ẑ_T`` are regressed onto
``z_1..z_T`` (PLDM's multi-step prediction term, no teacher forcing). Where the targets come from
is the difference between the approaches of the paper:

* ``target="online"``: the online encoder's own latents, with gradient into the targets too
  (PLDM / JEPA with VCReg; without a regulariser this collapses);
* ``target="detach"``: the same latents under a stop-gradient;
* ``target="ema"``: latents of an EMA copy of the encoder (pred_EMA), moved by
  :class:`torchrl.objectives.SoftUpdate`.

``train_encoder=False`` is phase 2 of the "Sep" approach: the encoder, trained before by L_VF,
is frozen and only the predictor learns.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.utils import NestedKey
from torch import nn

from torchrl_jepa.objectives.common import WindowKeys, WindowLoss, check_reduction, reduce

__all__ = ["JEPAPredictionLoss"]

TARGETS = ("online", "detach", "ema")


def batch_std(z: torch.Tensor) -> torch.Tensor:
    """Mean over time and latent dims of the std of ``z [B, T+1, D]`` over the batch (detached)."""
    z = z.detach().float()
    if z.shape[0] < 2:
        return z.new_zeros(())
    return z.std(dim=0).mean()


class _eval_mode:
    """Context manager putting ``module`` in eval mode and restoring its previous mode."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module
        self.modes: list[tuple[nn.Module, bool]] = []

    def __enter__(self) -> None:
        self.modes = [(m, m.training) for m in self.module.modules()]
        self.module.eval()

    def __exit__(self, *exc) -> None:
        for m, mode in self.modes:
            m.training = mode


class _frozen_parameters:
    """Context manager turning off ``requires_grad`` of ``module``'s parameters (gradients still
    flow through it to its inputs), restoring each flag afterwards."""

    def __init__(self, module: nn.Module) -> None:
        self.module = module
        self.flags: list[tuple[nn.Parameter, bool]] = []

    def __enter__(self) -> None:
        self.flags = [(p, p.requires_grad) for p in self.module.parameters()]
        for p, _ in self.flags:
            p.requires_grad_(False)

    def __exit__(self, *exc) -> None:
        for p, flag in self.flags:
            p.requires_grad_(flag)


class JEPAPredictionLoss(WindowLoss):
    r"""Multi-step latent prediction loss L_pred of a JEPA world model.

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    .. math::

        \mathcal{L}_\text{pred} = \frac{1}{B\,T\,D} \sum_{b,t,d}
            \big(\hat z_{t}[b, d] - \bar z_{t}[b, d]\big)^2, \qquad
        \hat z_{t+1} = P(\hat z_t, a_t),\ \hat z_0 = z_0 = E(s_0),

    where :math:`\bar z_t` are the targets (see ``target``). With ``teacher_forcing=True`` every
    prediction starts from an encoded frame instead: :math:`\hat z_{t+1} = P(z_t, a_t)`. With a
    planning ``distance`` d and ``distance_coeff`` λ > 0, the error as the planner reads it joins:
    :math:`\mathcal{L}_\text{pred} + \frac{\lambda}{B\,T} \sum_{b,t} d(\hat z_t, \bar z_t)^2`
    (for the spatial model d is measured on its head over the map, the only space MPPI's cost sees).

    Args:
        encoder (nn.Module): state encoder called as ``encoder(pixels)`` (or
            ``encoder(pixels, proprio)`` when it has ``proprio_dim > 0``), returning
            ``[B, T+1, D]``. Held through ``convert_to_functional``: its parameters live in
            ``encoder_params`` (the very ``nn.Parameter`` objects of the module, so several losses
            built on one encoder share them).
        predictor (nn.Module): latent dynamics ``predictor(z [..., D], a [..., A]) -> [..., D]``,
            any one-step module (rolled out one call per step); a
            ``rollout(z0 [B, D], actions [B, T, A]) -> [B, T, D]`` method, as
            :class:`torchrl_jepa.models.Predictor`'s, is used instead when present. Kept as a plain submodule: its parameters
            appear once in ``loss.parameters()``.

    Keyword Args:
        target (str): where the regression targets ``z_1..z_T`` come from. ``"online"``
            (default): the online latents, with gradient (to be paired with
            :class:`~torchrl_jepa.objectives.VCRegLoss`); ``"detach"``: the online latents under
            a stop-gradient; ``"ema"``: an EMA target encoder (``target_encoder_params``), moved
            after each optimiser step by ``SoftUpdate(loss, tau=...)``, whose ``tau`` is the
            momentum (``target <- (1 - tau) * target + tau * online``; e.g. ``tau=0.01``).
            The EMA target encoder reads ``pixels`` even when ``latent`` is given.
        ema (bool, optional): build the EMA target parameters. ``None`` (default): only when
            ``target="ema"``. ``True`` with another target keeps an EMA copy of the encoder
            (moved by ``SoftUpdate``, e.g. for evaluation) that the loss itself does not use.
            ``False`` with ``target="ema"`` is an error.
        teacher_forcing (bool): one-step predictions from every encoded ``z_t`` instead of the
            open-loop rollout from ``z_0``. Defaults to ``False`` (the paper and PLDM).
        train_encoder (bool): ``False`` freezes the encoder ("Sep" phase 2): the latents are
            computed under ``torch.no_grad()`` with the encoder in eval mode (BatchNorm uses and
            keeps its running statistics; the previous mode is restored afterwards), a given
            ``latent`` entry is detached, and only the predictor gets a gradient.
            Defaults to ``True``.
        distance (nn.Module, optional): the planning distance ``d(x [..., D], y [..., D]) ->
            [...]`` of ``distance_coeff`` (e.g. the value distance, a
            :class:`~torchrl_jepa.models.MappedDistance` over the spatial head). Kept as a plain
            submodule; with ``train_encoder=False`` it is frozen with the encoder (eval mode, no
            gradient to its parameters, only through it to the predictions).
        distance_coeff (float): λ, the weight of the squared planning distance between each
            prediction and its target. Defaults to ``0.0`` (the paper's L_pred); > 0 needs a
            ``distance``.
        weighted (bool): weigh each step's error by the window's ``step_weight`` entry
            ``[B, T+1]`` (``w[:, t]`` for the prediction of frame ``t + 1``), normalised by the
            mean weight of the batch's steps, so that weights of 1 give the unweighted loss
            (e.g. :meth:`Task.wall_step_weights <torchrl_jepa.tasks.Task.wall_step_weights>`).
            Defaults to ``False``.
        reduction (str, optional): ``"mean"`` (default) over batch, time and latent dims,
            ``"sum"`` of the per-step errors (each a mean over latent dims) over batch and time,
            or ``"none"``: ``loss_pred`` of shape ``[B, T]``.

    Window keys (see :mod:`torchrl_jepa.objectives.common`): ``pixels`` [B, T+1, ...],
    ``action`` [B, T+1, A] (``action[:, t]`` leads from frame ``t`` to ``t+1``; the action of the
    last frame is unused), precomputed latents [B, T+1, D] under the ``latent`` key if it is set
    (``set_keys(latent="latent")``; used as-is instead of encoding),
    ``velocity`` when the encoder has a proprioceptive input.

    Returns a TensorDict with ``loss_pred`` and the detached diagnostics ``pred_error_first``
    (mean squared error of the first prediction step), ``pred_error_last`` (of step ``T``) and
    ``latent_std`` (std of ``z`` over the batch, averaged over time steps and latent dims), and
    with ``distance_coeff`` > 0 ``pred_distance_last``, the mean planning distance
    :math:`d(\hat z_T, \bar z_T)` of the last step.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import SoftUpdate
        >>> from torchrl_jepa.models.encoders import StateEncoder
        >>> from torchrl_jepa.models.predictor import Predictor
        >>> from torchrl_jepa.objectives.prediction import JEPAPredictionLoss
        >>> encoder, predictor = StateEncoder.small(), Predictor(latent_dim=512, action_dim=2)
        >>> loss = JEPAPredictionLoss(encoder, predictor, target="ema")
        >>> updater = SoftUpdate(loss, tau=0.01)
        >>> window = TensorDict(
        ...     pixels=torch.randint(0, 256, (2, 5, 2, 64, 64), dtype=torch.uint8),
        ...     action=torch.randn(2, 5, 2),
        ...     batch_size=[2, 5],
        ... )
        >>> out = loss(window)
        >>> out["loss_pred"].backward()
        >>> updater.step()
        >>> sorted(out.keys())
        ['latent_std', 'loss_pred', 'pred_error_first', 'pred_error_last']
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Configurable tensordict keys (``loss.set_keys(name=key)``): those of
        :class:`~torchrl_jepa.objectives.common.WindowKeys` (``pixels``, ``proprio``, ``latent``), and

        Attributes:
            action (NestedKey): the actions ``[B, T+1, A]``. Defaults to ``"action"``.
            step_weight (NestedKey): the steps' weights ``[B, T+1]`` of ``weighted=True``.
                Defaults to ``"step_weight"``.
        """

        action: NestedKey = "action"
        step_weight: NestedKey = "step_weight"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_pred", "pred_error_first", "pred_error_last", "latent_std"]

    encoder: nn.Module
    encoder_params: TensorDictParams
    target_encoder_params: TensorDictParams
    predictor: nn.Module

    def __init__(
        self,
        encoder: nn.Module,
        predictor: nn.Module,
        *,
        target: str = "online",
        ema: bool | None = None,
        teacher_forcing: bool = False,
        train_encoder: bool = True,
        distance: nn.Module | None = None,
        distance_coeff: float = 0.0,
        weighted: bool = False,
        reduction: str | None = None,
    ) -> None:
        if target not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {target!r}")
        if ema is None:
            ema = target == "ema"
        elif not ema and target == "ema":
            raise ValueError("target='ema' needs the EMA target encoder: leave ema=None or True")
        if not callable(predictor):
            raise TypeError(
                f"predictor must be a module predictor(z, a) -> z, got {type(predictor).__name__}"
            )
        distance_coeff = float(distance_coeff)
        if not math.isfinite(distance_coeff) or distance_coeff < 0:
            raise ValueError(f"distance_coeff must be a finite number >= 0, got {distance_coeff}")
        if distance_coeff > 0 and not callable(distance):
            raise ValueError(
                f"distance_coeff={distance_coeff} needs a planning distance d(x, y), got"
                f" {type(distance).__name__}"
            )
        super().__init__()
        self._init_encoder(encoder, target=bool(ema))
        self.predictor = predictor
        self.distance = distance if distance_coeff > 0 else None
        self.distance_coeff = distance_coeff
        if self.distance is not None:
            self.out_keys = [*self.out_keys, "pred_distance_last"]
        self.target = target
        self.teacher_forcing = bool(teacher_forcing)
        self.train_encoder = bool(train_encoder)
        self.weighted = bool(weighted)
        self.reduction = check_reduction(reduction)

    @property
    def in_keys(self) -> list[NestedKey]:
        weight = [self.tensor_keys.step_weight] if self.weighted else []
        return [*super().in_keys, self.tensor_keys.action, *weight]

    def _step_weights(self, td: TensorDictBase) -> torch.Tensor:
        """The weights ``[B, T]`` of the window's predictions, normalised to mean 1."""
        key = self.tensor_keys.step_weight
        weight = td.get(key, None)
        if weight is None:
            raise KeyError(f"weighted=True needs the window's {key!r} entry [B, T+1]")
        if weight.shape != td.shape:
            raise ValueError(
                f"{key!r} must have shape [B, T+1] = {list(td.shape)}, got {list(weight.shape)}"
            )
        weight = weight[:, :-1].float()
        if self._checking() and not (torch.isfinite(weight).all() and (weight >= 0).all()):
            raise ValueError(f"{key!r} must be finite and >= 0")
        return weight / weight.mean().clamp_min(1e-12)

    def _check_action(self, td: TensorDictBase) -> torch.Tensor:
        key = self.tensor_keys.action
        action = td.get(key, None)
        if action is None:
            raise KeyError(f"the window has no {key!r} entry")
        adim = getattr(self.predictor, "action_dim", None)
        expected = [*td.shape, adim if adim is not None else "A"]
        if action.ndim != 3 or (adim is not None and action.shape[-1] != adim):
            raise ValueError(
                f"{key!r} must have shape [B, T+1, A] = {expected}, got {list(action.shape)}"
            )
        if self._checking() and not torch.isfinite(action).all():
            raise ValueError(f"{key!r} contains NaN or inf")
        return action

    def _latents(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Online latents ``z [B, T+1, D]`` and targets ``[B, T, D]``."""
        if self.train_encoder:
            z = self.online_latents(td)
            if self.target == "ema":
                targets = self.target_latents(td)[:, 1:]
            elif self.target == "detach":
                targets = z[:, 1:].detach()
            else:
                targets = z[:, 1:]
            return z, targets
        with torch.no_grad(), _eval_mode(self.encoder):
            z = self.online_latents(td).detach()
            targets = self.target_latents(td)[:, 1:] if self.target == "ema" else z[:, 1:]
        return z, targets

    def _rollout(self, z0: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Open-loop predictions ``[B, T, D]`` from ``z0 [B, D]``: the predictor's own
        ``rollout`` if it has one (the fast path), else one ``predictor(z, a)`` call per step."""
        rollout = getattr(self.predictor, "rollout", None)
        if callable(rollout):
            return rollout(z0, actions)
        z, preds = z0, []
        for t in range(actions.shape[1]):
            z = self.predictor(z, actions[:, t])
            if t == 0 and z.shape != z0.shape:
                raise ValueError(
                    f"predictor {type(self.predictor).__name__}(z [B, D], a [B, A]) must return"
                    f" [B, D] = {list(z0.shape)}, got {list(z.shape)}"
                )
            preds.append(z)
        return torch.stack(preds, dim=1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        self.check_window(tensordict, min_frames=2)
        action = self._check_action(tensordict)
        z, targets = self._latents(tensordict)
        if z.ndim != 3 or z.shape[:2] != tensordict.shape:
            raise ValueError(
                f"latents must have shape [B, T+1, D] = {[*tensordict.shape, 'D']}, "
                f"got {list(z.shape)}"
            )
        actions = action[:, :-1]  # a_0..a_{T-1}; the last frame's action leads outside the window
        if self.teacher_forcing:
            preds = self.predictor(z[:, :-1], actions)
        else:
            preds = self._rollout(z[:, 0], actions)
        err = (preds.float() - targets.float()).pow(2).mean(-1)  # [B, T]
        err_steps = err.detach().mean(0)
        weight = self._step_weights(tensordict) if self.weighted else None
        loss, extra = err, {}
        if self.distance is not None:
            if self.train_encoder:
                d = self.distance(preds, targets).float()  # [B, T]
            else:  # frozen with the encoder: a gradient to the predictor only
                with _frozen_parameters(self.distance), _eval_mode(self.distance):
                    d = self.distance(preds, targets).float()
            loss = err + self.distance_coeff * d.pow(2)
            extra["pred_distance_last"] = d.detach()[:, -1].mean()
        if weight is not None:
            loss = loss * weight
        out = TensorDict(
            {
                "loss_pred": reduce(loss, self.reduction),
                "pred_error_first": err_steps[0],
                "pred_error_last": err_steps[-1],
                "latent_std": batch_std(z),
                **extra,
            },
            batch_size=[],
        )
        self._clear_weakrefs(tensordict, out, "encoder_params", "target_encoder_params")
        return out
