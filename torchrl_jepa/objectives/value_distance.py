"""L_VF: IQL expectile TD loss for a goal-conditioned value ``V(s, g) = -d(E(s), E(g))``.

Implements eq. 1 of the paper (§3.2, "IQL for JEPA models"): the state encoder ``E_θ`` of a
JEPA model is trained so that the negated latent distance approximates the optimal value
``V*`` of the reaching cost ``C(s, a, g) = 1[s ≠ g]``. With ``d`` the Euclidean distance this
is the paper's VF approach, with the Interval Quasimetric Embedding (:class:`IQE`) it is
VF_quasi (:meth:`ValueDistanceLoss.quasi`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torch import Tensor, nn

from torchrl_jepa.models.distances import EuclideanDistance, make_distance
from torchrl_jepa.objectives.common import (
    WindowKeys,
    WindowLoss,
    check_open_unit,
    check_reduction,
    reduce,
)

__all__ = ["PAPER_HYPERPARAMETERS", "ValueDistanceLoss"]

#: The paper's value-loss hyperparameters per distance (appendix "Experiment settings"): the
#: defaults of :class:`ValueDistanceLoss` (Euclidean, VF) and :meth:`ValueDistanceLoss.quasi`
#: (IQE, VF_quasi), and of the trainer when ``gamma``/``expectile`` are None.
PAPER_HYPERPARAMETERS = {
    "euclidean": {"gamma": 0.98, "expectile": 0.80},
    "iqe": {"gamma": 0.93, "expectile": 0.60},
}


def _at_least_float32(z: Tensor) -> Tensor:
    """Cast bf16/fp16 latents to float32 (float64 stays float64)."""
    return z if z.dtype == torch.float64 else z.float()


class ValueDistanceLoss(WindowLoss):
    r"""IQL value loss :math:`\mathcal{L}_\text{VF}` of the paper (eq. 1) on ``[B, T+1]`` windows.

    Windows are ``[B, T+1]`` TensorDicts; a TorchRL ``SliceSampler`` batch is flat: sample with
    ``SliceSampler(..., output_layout="batch_time")`` or ``batch.reshape(-1, slice_len)``.

    The value is :math:`V_\theta(s, g) = -d(\mathcal{E}_\theta(s), \mathcal{E}_\theta(g))`, always
    with the argument order ``V(state, goal)`` (``d(x=state, y=goal)``). For each window
    :math:`s_0..s_T` and each goal :math:`g_n`:

    .. math::

        x_{t,n} = -\mathbf{1}[s_t \neq g_n] + \gamma V_{\bar\theta}(s_{t+1}, g_n)
                  - V_\theta(s_t, g_n), \qquad
        \ell_{t,n} = |\tau - \mathbf{1}[x_{t,n} < 0]| \, x_{t,n}^2,

    for ``t`` in ``[0, T-1]``. With ``τ > 0.5`` targets above the current value weigh more
    (optimistic, towards the best in-data path).

    **Goals** (``N = use_last_state_goal + num_random_goals`` per window, in this order):

    * ``n = 0`` (if ``use_last_state_goal``): the last frame ``s_T`` of the window itself; it
      anchors the values, since at ``t = T-1`` the target is ``-1 + γ·V(s_T, s_T) = -1``;
    * then ``num_random_goals`` frames drawn uniformly, with replacement, from all ``B·(T+1)``
      frames of the batch and shared by all windows. Frame ``n`` is the flat (row-major
      ``(b, t)``) index ``torch.randint(B * (T+1), (num_random_goals,), generator=generator)``
      (one call per forward); pass a seeded ``generator`` for reproducible goals;
    * last, if the window carries a ``goal`` sub-TensorDict ``[B, T+1]`` (``pixels``, the
      proprioception if the encoder takes it, ``episode``, ``step``; added by
      :class:`~torchrl_jepa.data.goals.TrajectoryGoals`), each state ``s_t`` is also paired with
      its own goal ``goal[:, t]`` (HILP's relabelled goals: reachable ones from the state's own
      trajectory). The goal is encoded online (with gradient) and bootstrapped with the same
      goal: ``x = -1[s_t ≠ g_t] + γ V̄(s_{t+1}, g_t) - V(s_t, g_t)``.

    **Indicator.** ``s_t == g_n`` iff their ``(episode, step)`` indices are equal, never by value:
    two frames with identical pixels but different indices are different states. Following the
    paper's formula exactly there is no HILP-style mask on the bootstrap term: when
    ``s_t == g_n``, ``x = γ·V̄(s_{t+1}, g_n) - V(g_n, g_n)``. Since ``V(g, g) = 0`` identically for a
    distance, such terms carry no gradient into ``V_θ`` (they only shift the diagnostics).

    **Latents.** ``V_θ(s_t, g_n)`` uses online latents for both arguments (with gradient, read
    from the ``latent`` key when it is set and present, else encoded from ``pixels``).
    ``V_θ̄(s_{t+1}, g_n)`` uses, by default (``target_encoder=False``), the online latents under
    a stop-gradient (``θ̄ = sg(θ)``): exactly what a target encoder copied after every step gives
    (``HardUpdate`` with interval 1, the trainer's), without its second encoder pass. With
    ``target_encoder=True`` it uses an EMA target encoder (``target_encoder_params``, moved by
    :class:`torchrl.objectives.SoftUpdate`) for both arguments, always encoded from ``pixels``
    (on a toy grid a slow EMA, ``tau=0.005``, learned a worse distance than the stop-gradient:
    ``examples/value_distance_grid.py --ema``). The distance module is a plain submodule
    (IQE's mixing weight ``raw_alpha`` is trained through ``V_θ``); the target side applies it with
    its current parameters under ``torch.no_grad()``. This is the paper's own definition of
    ``θ̄`` (a stop-gradient) for the distance; the EMA lag is kept for the encoder only, since a
    lagged copy of one scalar mixing weight brings no stability and a single distance module
    keeps the state dict simple and is what a planner reuses. Distances are computed in at least
    float32 (latents are cast with ``.float()``, float64 is kept).

    **Reduction.** ``"none"`` returns the per-term loss ``[B, T, N]``; ``"mean"`` averages over all
    ``B·T·N`` terms ``(b, t, n)``, i.e. the paper's ``Σ_n Σ_t`` per window divided by ``T·N`` and
    averaged over windows; ``"sum"`` sums all terms. Windows are assumed to be full (no padding
    masks, as sampled by the project's replay buffer).

    Hyperparameters: the defaults are the paper's VF (Euclidean) values ``γ = 0.98``,
    ``τ = 0.80``; for VF_quasi (IQE) the paper uses ``γ = 0.93``, ``τ = 0.60``, the defaults of
    :meth:`quasi`.

    Args:
        encoder: state encoder ``encoder(pixels[, proprio]) -> [..., D]`` (e.g.
            :class:`~torchrl_jepa.models.encoders.StateEncoder`), held functionally with EMA target params.
        distance: ``d(x [..., D], y [..., D]) -> [...]``, e.g. :class:`EuclideanDistance` or
            :class:`IQE` (:func:`~torchrl_jepa.models.distances.make_distance`).

    Keyword Args:
        gamma: discount γ in (0, 1). Defaults to 0.98.
        expectile: expectile τ in (0, 1). Defaults to 0.8.
        num_random_goals: random goals per batch (>= 0). Defaults to 16.
        use_last_state_goal: add each window's last frame as its own goal. Defaults to True.
        target_encoder: keep EMA target encoder parameters for ``V_θ̄`` (then move them with
            ``SoftUpdate``). ``False`` (default): ``V_θ̄`` reads the online latents under a
            stop-gradient; no target parameters, no updater needed, one encoder pass fewer.
        reduction: ``"mean"`` (default when None), ``"sum"`` or ``"none"``.
        generator: optional :class:`torch.Generator` for the random goal indices (also settable
            later as the ``generator`` attribute); None uses the global RNG of the latents' device.

    Output (``forward``): a TensorDict with ``loss_value`` (scalar, or ``[B, T, N]`` for
    ``reduction="none"``) and detached scalar diagnostics ``value_mean``, ``value_min``,
    ``value_max`` (of ``V_θ(s_t, g_n)`` over the grid), ``positive_residual_fraction`` (fraction
    of ``x > 0``) and ``one_step_distance`` (mean online ``d(E(s_t), E(s_{t+1}))``; about 1 once
    values are learnt).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_jepa.models.encoders import StateEncoder
        >>> from torchrl_jepa.models.distances import EuclideanDistance
        >>> from torchrl_jepa.objectives.value_distance import ValueDistanceLoss
        >>> _ = torch.manual_seed(0)
        >>> loss_fn = ValueDistanceLoss(
        ...     StateEncoder.small(), EuclideanDistance(), num_random_goals=4,
        ...     generator=torch.Generator().manual_seed(0))
        >>> optim = torch.optim.Adam(loss_fn.parameters(), lr=1e-3)
        >>> B, T1 = 2, 4
        >>> td = TensorDict({
        ...     "pixels": torch.randint(0, 256, (B, T1, 2, 64, 64), dtype=torch.uint8),
        ...     "episode": torch.arange(B)[:, None].expand(B, T1),
        ...     "step": torch.arange(T1).expand(B, T1),
        ... }, batch_size=[B, T1])
        >>> out = loss_fn(td)
        >>> out["loss_value"].shape
        torch.Size([])
        >>> out["loss_value"].backward()
        >>> optim.step()
        >>> loss_fn.set_keys(pixels="obs")  # read td["obs"] instead of td["pixels"]
    """

    @dataclass
    class _AcceptedKeys(WindowKeys):
        """Configurable tensordict keys (``loss.set_keys(name=key)``): those of
        :class:`~torchrl_jepa.objectives.common.WindowKeys` (``pixels``, ``proprio``, ``latent``), and

        Attributes:
            episode (NestedKey): integer episode id ``[B, T+1]``, with ``step`` the identity of a
                state for the ``s == g`` indicator. Defaults to ``"episode"``.
            step (NestedKey): integer time index within the episode ``[B, T+1]``. Defaults to
                ``"step"``.
            goal (NestedKey, optional): a sub-TensorDict ``[B, T+1]`` of one goal per state (e.g.
                :class:`~torchrl_jepa.data.TrajectoryGoals`' ``"goal"``), with the
                ``pixels``/``proprio``/``episode``/``step`` keys above. Defaults to ``None``: no
                own goals are read; ``set_keys(goal="goal")`` adds them.
        """

        episode: NestedKey = "episode"
        step: NestedKey = "step"
        goal: NestedKey | None = None

    tensor_keys: _AcceptedKeys
    default_keys = _AcceptedKeys
    out_keys = [
        "loss_value",
        "value_mean",
        "value_min",
        "value_max",
        "positive_residual_fraction",
        "one_step_distance",
    ]

    distance: nn.Module

    def __init__(
        self,
        encoder: nn.Module,
        distance: nn.Module,
        *,
        gamma: float = PAPER_HYPERPARAMETERS["euclidean"]["gamma"],
        expectile: float = PAPER_HYPERPARAMETERS["euclidean"]["expectile"],
        num_random_goals: int = 16,
        use_last_state_goal: bool = True,
        target_encoder: bool = False,
        reduction: str | None = None,
        generator: torch.Generator | None = None,
    ) -> None:
        gamma = check_open_unit("gamma", gamma)
        expectile = check_open_unit("expectile", expectile)
        reduction = check_reduction(reduction)
        if isinstance(num_random_goals, bool) or int(num_random_goals) != num_random_goals:
            raise TypeError(f"num_random_goals must be an int, got {num_random_goals!r}")
        if num_random_goals < 0:
            raise ValueError(f"num_random_goals must be >= 0, got {num_random_goals}")
        if num_random_goals == 0 and not use_last_state_goal:
            raise ValueError("no goals: set num_random_goals > 0 or use_last_state_goal=True")
        if not callable(distance):
            raise TypeError(f"distance must be a callable nn.Module, got {type(distance).__name__}")
        super().__init__()
        self._init_encoder(encoder, target=bool(target_encoder))
        self.distance = distance
        self.gamma = gamma
        self.expectile = expectile
        self.num_random_goals = int(num_random_goals)
        self.use_last_state_goal = bool(use_last_state_goal)
        self.reduction = reduction
        self.generator = generator

    # ------------------------------------------------------------------ factories
    @classmethod
    def euclidean(cls, encoder: nn.Module, **kwargs) -> ValueDistanceLoss:
        """VF: ``V = -||E(s) - E(g)||_2`` with the paper's ``γ = 0.98``, ``τ = 0.80`` defaults."""
        return cls(encoder, EuclideanDistance(), **kwargs)

    @classmethod
    def quasi(
        cls,
        encoder: nn.Module,
        latent_dim: int | None = None,
        *,
        gamma: float = PAPER_HYPERPARAMETERS["iqe"]["gamma"],
        expectile: float = PAPER_HYPERPARAMETERS["iqe"]["expectile"],
        num_components: int | None = None,
        dim_per_component: int | None = None,
        alpha_init: float = -1.0,
        **kwargs,
    ) -> ValueDistanceLoss:
        """VF_quasi: ``V = -IQE(E(s), E(g))`` with the paper's ``γ = 0.93``, ``τ = 0.60`` defaults.

        Args:
            encoder: the state encoder.
            latent_dim: size D of the encoder output; None reads ``encoder.latent_dim`` (or
                ``encoder.out_dim``).
            gamma, expectile: as in the constructor, with the paper's IQE values as defaults.
            num_components, dim_per_component: IQE sizes, see
                :func:`~torchrl_jepa.models.distances.make_distance` (default ``k = 8``, so
                ``K = D / 8``: 64 x 8 for D = 512).
            alpha_init: initial pre-sigmoid weight of the max in the ``"maxmean"`` reduction.
            **kwargs: other constructor arguments (``num_random_goals``, ``reduction``...).
        """
        if latent_dim is None:
            latent_dim = getattr(encoder, "latent_dim", None) or getattr(encoder, "out_dim", None)
            if latent_dim is None:
                raise ValueError(
                    "latent_dim is required: the encoder has no latent_dim/out_dim attribute"
                )
        iqe_kwargs: dict = {"alpha_init": alpha_init}
        if num_components is not None:
            iqe_kwargs["num_components"] = num_components
        if dim_per_component is not None:
            iqe_kwargs["dim_per_component"] = dim_per_component
        distance = make_distance("iqe", int(latent_dim), **iqe_kwargs)
        return cls(encoder, distance, gamma=gamma, expectile=expectile, **kwargs)

    # ------------------------------------------------------------------ keys
    @property
    def in_keys(self) -> list[NestedKey]:
        """Keys read by :meth:`forward` (``latent`` is optional and not listed)."""
        return [*super().in_keys, self.tensor_keys.episode, self.tensor_keys.step]

    @property
    def num_goals(self) -> int:
        """Goals per window, ``N = use_last_state_goal + num_random_goals``."""
        return int(self.use_last_state_goal) + self.num_random_goals

    # ------------------------------------------------------------------ helpers
    def value(self, state_latent: Tensor, goal_latent: Tensor) -> Tensor:
        """``V(state, goal) = -d(state_latent, goal_latent)`` on latents ``[..., D]`` (broadcast)."""
        return -self.distance(_at_least_float32(state_latent), _at_least_float32(goal_latent))

    def _index(self, td: TensorDictBase, name: str) -> Tensor:
        key = getattr(self.tensor_keys, name)
        value = td.get(key, None)
        if value is None:
            raise KeyError(
                f"{type(self).__name__} needs the integer {name} index {key!r} [B, T+1] to decide "
                f"s_t == g by (episode, step); it has keys {list(td.keys(True, True))}"
            )
        if value.ndim == td.batch_dims + 1 and value.shape[-1] == 1:
            value = value.squeeze(-1)
        if value.shape != td.shape:
            raise ValueError(
                f"{key!r} must have shape {list(td.shape)} (the window's), got {list(value.shape)}"
            )
        if value.is_floating_point() or value.is_complex():
            raise TypeError(f"{key!r} must be an integer tensor, got {value.dtype}")
        return value

    def _sample_goal_indices(self, num_frames: int, device: torch.device) -> Tensor:
        gen = self.generator
        sample_device = gen.device if gen is not None else device
        idx = torch.randint(
            num_frames, (self.num_random_goals,), generator=gen, device=sample_device
        )
        return idx.to(device)

    def _goal_grid(
        self, z: Tensor, episode: Tensor, step: Tensor, idx: Tensor | None
    ) -> tuple[Tensor | None, Tensor | None, Tensor | None, Tensor | None]:
        """Split goals: (last-state latents [B, 1, D], ids [B, 1, 2]), (random [R, D], ids [R, 2])."""
        ids = torch.stack([episode, step], dim=-1)  # [B, T+1, 2]
        last_z = last_ids = rand_z = rand_ids = None
        if self.use_last_state_goal:
            last_z, last_ids = z[:, -1:], ids[:, -1:]
        if idx is not None:
            rand_z, rand_ids = z.flatten(0, 1)[idx], ids.flatten(0, 1)[idx]
        return last_z, last_ids, rand_z, rand_ids

    def _distances(self, states: Tensor, last_z: Tensor | None, rand_z: Tensor | None) -> Tensor:
        """``d(states [B, T, D], goals) -> [B, T, N]`` (last-state goal first, then random)."""
        parts = []
        if last_z is not None:
            parts.append(self.distance(states, last_z.expand_as(states))[..., None])
        if rand_z is not None:
            parts.append(self.distance(states[:, :, None, :], rand_z[None, None, :, :]))
        return torch.cat(parts, dim=-1)

    def _own_goal_terms(
        self, goals: TensorDictBase, td: TensorDictBase, z: Tensor, z_target: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """``V(s_t, g_t)``, ``V̄(s_{t+1}, g_t)`` and ``1[s_t ≠ g_t]``, each ``[B, T, 1]``."""
        if goals.shape != td.shape:
            raise ValueError(
                f"{self.tensor_keys.goal!r} must be a [B, T+1] = {list(td.shape)} TensorDict of "
                f"one goal per state, got batch_size {list(goals.shape)}"
            )
        zg = _at_least_float32(self._encode(goals[:, :-1], self.encoder_params))  # [B, T, D]
        if self.has_target:
            with torch.no_grad():
                zg_target = self._encode(goals[:, :-1], self.target_encoder_params)
            zg_target = _at_least_float32(zg_target)
        else:
            zg_target = zg.detach()
        ids = torch.stack([self._index(goals, "episode"), self._index(goals, "step")], -1)
        state_ids = torch.stack([self._index(td, "episode"), self._index(td, "step")], -1)
        cost = (state_ids[:, :-1] != ids[:, :-1]).any(-1)[..., None]
        value = -self.distance(z[:, :-1], zg)[..., None]
        with torch.no_grad():
            next_value = -self.distance(z_target[:, 1:], zg_target)[..., None]
        return value, next_value, cost

    # ------------------------------------------------------------------ forward
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Compute ``loss_value`` and diagnostics on a ``[B, T+1]`` window (not modified)."""
        td = tensordict
        self.check_window(td, min_frames=2)
        if self.has_target and td.get(self.tensor_keys.pixels, None) is None:
            raise KeyError(
                f"{type(self).__name__} needs {self.tensor_keys.pixels!r} for the target latents "
                f"V_θ̄(s_t+1, g), even when {self.tensor_keys.latent!r} is given"
            )
        episode = self._index(td, "episode")
        step = self._index(td, "step")
        batch, frames = td.shape

        z = _at_least_float32(self.online_latents(td))  # [B, T+1, D], with gradient
        # [B, T+1, D], no gradient: the target encoder's, or the online latents' stop-gradient
        z_target = _at_least_float32(self.target_latents(td)) if self.has_target else z.detach()
        if z.shape[:2] != td.shape or z.ndim != 3:
            raise ValueError(f"latents must have shape [B, T+1, D], got {list(z.shape)}")

        idx = None
        if self.num_random_goals > 0:
            idx = self._sample_goal_indices(batch * frames, z.device)
        last_z, last_ids, rand_z, rand_ids = self._goal_grid(z, episode, step, idx)
        last_zt, _, rand_zt, _ = self._goal_grid(z_target, episode, step, idx)

        # Indicator 1[s_t != g_n] by (episode, step): [B, T, N]
        state_ids = torch.stack([episode, step], dim=-1)[:, :-1]  # [B, T, 2]
        not_goal = []
        if last_ids is not None:
            not_goal.append((state_ids != last_ids).any(-1)[..., None])
        if rand_ids is not None:
            not_goal.append((state_ids[:, :, None, :] != rand_ids[None, None]).any(-1))
        cost = torch.cat(not_goal, dim=-1).to(z.dtype)

        value = -self._distances(z[:, :-1], last_z, rand_z)  # V_θ(s_t, g_n)
        with torch.no_grad():
            next_value = -self._distances(z_target[:, 1:], last_zt, rand_zt)  # V_θ̄(s_t+1, g_n)
        key = self.tensor_keys.goal
        goals = None if key is None else td.get(key, None)
        if goals is not None:  # each state's own (relabelled) goal: one more column
            goal_value, goal_next, goal_cost = self._own_goal_terms(goals, td, z, z_target)
            value = torch.cat([value, goal_value], dim=-1)
            next_value = torch.cat([next_value, goal_next], dim=-1)
            cost = torch.cat([cost, goal_cost.to(cost.dtype)], dim=-1)
        x = -cost + self.gamma * next_value - value
        weight = torch.where(x < 0, 1.0 - self.expectile, self.expectile)
        per_term = weight * x.pow(2)  # [B, T, N]
        loss = reduce(per_term, self.reduction)

        with torch.no_grad():
            v = value.detach()
            diagnostics = {
                "value_mean": v.mean(),
                "value_min": v.min(),
                "value_max": v.max(),
                "positive_residual_fraction": (x > 0).to(v.dtype).mean(),
                "one_step_distance": self.distance(z[:, :-1], z[:, 1:]).mean(),
            }
        return TensorDict({"loss_value": loss, **diagnostics}, batch_size=[])
