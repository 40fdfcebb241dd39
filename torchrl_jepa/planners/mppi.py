"""MPPI planning in a JEPA latent space, as a TorchRL ``MPCPlannerBase`` (paper §4.2, appendix).

Per call and per problem, with mean plan ``U [H, A]`` and std ``s [H, A]`` (``Σ = diag(s²)``):

1. warm start: ``U`` = the previous plan shifted by the number of executed steps and padded at the
   end (zeros, or its last action); a fresh ``U = 0`` without a previous plan. ``s`` starts at the
   configured noise std every call.
2. ``I`` iterations of: ``K`` candidates ``a_k = proj(U + s * ε_k)``, ``ε_k ~ N(0, I)`` (or,
   with ``noise_beta`` β > 0, unit-variance noise coloured along the horizon, spectrum ∝ 1/f^β:
   :func:`colored_noise`), projected onto the action set (norm ball); imagined through
   :meth:`LatentGoalEnv.imagine`; cost
   ``c_k = Σ_t d(z_{t+1}, z_g)`` (or the terminal distance only, or a discounted sum); weights
   ``w = softmax(-(c - min c) / λ)`` (optionally over the ``top_k`` best only); ``U ← Σ_k w_k a_k``
   and ``s ← clamp(sqrt(Σ_k w_k (a_k - U)²), min_std, max_std)``.
3. returns the full ``U`` (the plan); its first action is the MPC action.

Differences from ``torchrl.modules.MPPIPlanner`` (see the torchrl notes §1): max-subtracted softmax
(no NaN for costs of any size), warm start, min/max std, noise in the action set's units, no
autograd graph, a fused imagination loop without TensorDicts, batched over problems in bounded
row chunks, an optional bf16 predictor and an explicit ``torch.Generator``.

The settings (:class:`~torchrl_jepa.planners.config.MPPIConfig`, its noise units and presets) live
in :mod:`torchrl_jepa.planners.config`.

Determinism: all sampling uses one ``torch.Generator`` (the planner's, or the one passed to
:meth:`MPPIPlanner.plan`). Noise is drawn problem by problem, so planning ``E`` problems in one
call gives exactly the plans of ``E`` consecutive single-problem calls that share the generator,
whatever the chunking; the first problem of a batch gets the plan of a single call with the same
seed.
"""

from __future__ import annotations

import math

import torch
from tensordict import NestedKey, TensorDictBase
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_jepa.checks import check_finite
from torchrl_jepa.envs.latent import (
    GOAL_NAME,
    NONFINITE_HINT,
    LatentGoalEnv,
    check_floating,
    state_name,
)
from torchrl_jepa.planners.config import (
    COST_MODES,
    PAD_MODES,
    PRESETS,
    MPPIConfig,
    get_config,
    register_preset,
)

__all__ = [
    "CEMPlanner",
    "colored_noise",
    "COST_MODES",
    "MPPIConfig",
    "MPPIPlanner",
    "PAD_MODES",
    "PRESETS",
    "register_preset",
    "get_config",
    "shift_plan",
]


def shift_plan(
    prev_plan: torch.Tensor, shift: int, horizon: int, pad: str = "zero"
) -> torch.Tensor:
    """Warm-start mean: drop the ``shift`` executed steps, then cut or pad to ``horizon``.

    Args:
        prev_plan: float [..., H', A], the previous mean plan (its step 0 was executed first).
        shift: number of steps executed since that plan was made (>= 0).
        horizon: length H of the new plan.
        pad: ``"zero"`` pads with zeros; ``"last"`` repeats the last kept action (or the last
            action of ``prev_plan`` when nothing is kept).

    Returns:
        float [..., H, A]: ``out[..., t, :] = prev_plan[..., t + shift, :]`` where that exists.
    """
    if shift < 0:
        raise ValueError(f"shift must be >= 0, got {shift}")
    if horizon < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    if pad not in PAD_MODES:
        raise ValueError(f"pad must be one of {PAD_MODES}, got {pad!r}")
    kept = prev_plan[..., shift : shift + horizon, :]
    missing = horizon - kept.shape[-2]
    if missing == 0:
        return kept.clone()
    if pad == "zero" or prev_plan.shape[-2] == 0:
        filler = prev_plan.new_zeros((*prev_plan.shape[:-2], missing, prev_plan.shape[-1]))
    else:
        last = kept[..., -1:, :] if kept.shape[-2] else prev_plan[..., -1:, :]
        filler = last.expand(*last.shape[:-2], missing, last.shape[-1])
    return torch.cat([kept, filler], dim=-2)


def colored_noise(white: torch.Tensor, beta: float, dim: int = -2) -> torch.Tensor:
    """``white`` (i.i.d. N(0, 1)) filtered along ``dim`` to a power spectrum ``∝ 1 / f^β``, each
    element still of unit variance (iCEM's coloured noise). ``beta = 0`` returns ``white``.

    A circular filter of gain ``f^(-β/2)`` (the zero frequency gets the lowest nonzero one's gain):
    ``y = h ⊛ x / ||h||``, so ``Var(y_t) = 1`` at every step and the correlation between steps
    grows with β (β = 2: Brownian-like)."""
    if beta == 0:
        return white
    n = white.shape[dim]
    freqs = torch.fft.rfftfreq(n, device=white.device, dtype=torch.float64)
    freqs[0] = freqs[1] if n > 1 else 1.0
    gain = freqs.pow(-beta / 2)
    kernel = torch.fft.irfft(gain, n=n)
    gain = gain / kernel.norm()  # unit output variance: Var(y_t) = ||h||²
    x = torch.movedim(white, dim, -1).double()
    y = torch.fft.irfft(torch.fft.rfft(x) * gain, n=n)
    return torch.movedim(y.to(white.dtype), -1, dim)


def mppi_weights(costs: torch.Tensor, temperature: float, top_k: int | None = None) -> torch.Tensor:
    """NaN-safe MPPI weights ``softmax(-(c - min c) / λ)`` over the last dim.

    NaN costs count as +inf (weight 0); ``top_k`` keeps only the ``top_k`` lowest costs; a row
    whose costs are all +inf/NaN gets uniform weights.
    """
    c = torch.nan_to_num(costs.float(), nan=math.inf, posinf=math.inf)
    c = c.clamp_min(-torch.finfo(c.dtype).max)  # -inf -> most negative finite
    if top_k is not None and top_k < c.shape[-1]:
        idx = c.topk(top_k, dim=-1, largest=False).indices
        keep = torch.zeros_like(c, dtype=torch.bool).scatter_(-1, idx, True)
        c = torch.where(keep, c, torch.full_like(c, math.inf))
    cmin = c.amin(-1, keepdim=True)
    logits = -(c - cmin) / temperature
    logits = torch.where(torch.isfinite(cmin), logits, torch.zeros_like(logits))
    return torch.softmax(logits, dim=-1)


class MPPIPlanner(MPCPlannerBase):
    """MPPI over a :class:`~torchrl_jepa.envs.latent.LatentGoalEnv`, usable as a TorchRL policy.

    Args:
        env: the imagination env (predictor + planning distance + action bound).
        config: an :class:`MPPIConfig`, a preset name (``"wall_ws"``, ``"wall_wb"``, ``"maze"``)
            or ``None`` (defaults).
        seed: seed of the planner's generator (``None``: a random seed).
        generator: use this ``torch.Generator`` instead (exclusive with ``seed``).
        action_key: where :meth:`forward` writes the first action.
        plan_key: where :meth:`forward` writes the full mean plan ``[..., H, A]`` and reads the
            previous one for the warm start.
        shift: steps executed between two :meth:`forward` calls (1 for ``env.rollout``).
        **overrides: :class:`MPPIConfig` fields replacing those of ``config``.

    As a policy: ``planner(td)`` reads ``"latent"``, ``"goal_latent"`` (and ``"proprio"``) with
    any batch dims ``[*B]``, warm-starts from ``td[plan_key]`` if present (rows with
    ``td["is_init"]`` True start fresh), and writes ``td["action"] [*B, A]`` (the first action of
    the plan) and ``td[plan_key] [*B, H, A]``. ``env.rollout(n, planner)`` carries the plan from
    one step to the next. In a TorchRL ``Collector`` (or any loop that resets some rows), add
    ``torchrl.envs.InitTracker()`` to the env: without its ``is_init`` key a reset row keeps the
    previous episode's plan as its warm start. For closed-loop evaluation with several executed
    steps per plan, call :meth:`plan` directly.

    Example:
        >>> planner = MPPIPlanner(env, "wall_wb", num_samples=200, horizon=32, seed=0)
        >>> plan = planner.plan(z, z_goal)                        # [E, 32, 2]
        >>> plan = planner.plan(z2, z_goal, prev_plan=plan, shift=4, horizon=28)
    """

    def __init__(
        self,
        env: LatentGoalEnv,
        config: MPPIConfig | str | None = None,
        *,
        seed: int | None = None,
        generator: torch.Generator | None = None,
        action_key: NestedKey = "action",
        plan_key: NestedKey = "plan",
        shift: int = 1,
        **overrides,
    ) -> None:
        if not callable(getattr(env, "imagine", None)):
            raise TypeError(f"env must provide imagine() (a LatentGoalEnv), got {type(env)}")
        super().__init__(env, action_key=action_key)
        self.config = get_config(config, **overrides)
        self.action_key = action_key
        self.plan_key = plan_key
        self.out_keys = [action_key, plan_key]
        if shift < 0:
            raise ValueError(f"shift must be >= 0, got {shift}")
        self.shift = int(shift)
        if generator is not None and seed is not None:
            raise ValueError("give seed or generator, not both")
        if generator is None:
            generator = torch.Generator(device=env.device)
            if seed is None:
                generator.seed()
            else:
                generator.manual_seed(int(seed))
        self.generator = generator

    # ------------------------------------------------------------------ configuration
    def set_seed(self, seed: int) -> None:
        """Reseed the planner's generator."""
        self.generator.manual_seed(int(seed))

    @property
    def horizon(self) -> int:
        return self.config.horizon

    @property
    def num_samples(self) -> int:
        return self.config.num_samples

    @property
    def chunk_rows(self) -> int:
        """Rows (problems × samples) imagined per chunk: the config's, else the env's."""
        return self.config.chunk_size or self.env.chunk_size

    # ------------------------------------------------------------------ planning
    @torch.no_grad()
    def plan(
        self,
        z: torch.Tensor,
        goal: torch.Tensor,
        horizon: int | None = None,
        prev_plan: torch.Tensor | None = None,
        shift: int = 1,
        generator: torch.Generator | None = None,
        return_info: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Plan E problems at once.

        Args:
            z: float [E, S] current states (``S = latent_dim + proprio_dim``: the latent, with
                the proprioception concatenated when the env has it), or [S] for one problem.
                Planning computes in float32 (float64 inputs are cast; integer ones refused).
            goal: float [E, D] goal latents, or [D] (shared by all problems).
            horizon: plan length H (default: ``config.horizon``); may change from call to call,
                e.g. ``min(H, steps left)``.
            prev_plan: float [E, H', A], the plan returned by the previous call for the same
                problems (or None: start from zeros). Any H'.
            shift: steps of ``prev_plan`` executed since it was made (the MPC's ``replan_every``);
                the warm start is ``prev_plan[:, shift:]`` padded to H (``config.pad``).
            generator: sampling generator for this call (default: the planner's).
            return_info: also return diagnostics.

        Raises:
            ValueError: for wrong shapes, or a NaN / inf in ``z`` or ``goal`` (naming the key
                and the batch rows; one ``isfinite`` pass each, the imagined steps are not
                checked).

        Returns:
            float32 [E, H, A] mean plans inside the action set (``[H, A]`` for unbatched ``z``);
            execute ``plan[:, :shift]`` and call again with ``prev_plan=plan``. With
            ``return_info``, also a dict of ``"std"`` [E, H, A], ``"min_cost"`` [E] (best sample),
            ``"expected_cost"`` [E] (weighted mean sample cost) and ``"ess"`` [E] (effective
            sample size ``1 / Σ w²``) of the last iteration.
        """
        cfg, env = self.config, self.env
        horizon = cfg.horizon if horizon is None else horizon
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int, got {horizon!r}")
        if isinstance(shift, bool) or not isinstance(shift, int) or shift < 0:
            raise ValueError(f"shift must be an int >= 0, got {shift!r}")
        unbatched = z.ndim == 1
        if unbatched:
            z = z[None]
            if prev_plan is not None and prev_plan.ndim == 2:
                prev_plan = prev_plan[None]
        if z.ndim != 2 or z.shape[-1] != env.state_dim:
            raise ValueError(
                f"z must have shape [E, {env.state_dim}] (latent_dim {env.latent_dim} + "
                f"proprio_dim {env.proprio_dim}), got {list(z.shape)}"
            )
        check_floating(state_name(env.proprio_dim), z)
        check_finite(z, state_name(env.proprio_dim), NONFINITE_HINT)
        e, a_dim = z.shape[0], env.action_dim
        if goal.ndim not in (1, 2) or goal.shape[-1] != env.latent_dim:
            raise ValueError(
                f"goal latent must have shape [E, {env.latent_dim}] or [{env.latent_dim}], "
                f"got {list(goal.shape)}"
            )
        check_floating(GOAL_NAME, goal)
        check_finite(goal, GOAL_NAME, NONFINITE_HINT)
        if goal.ndim == 1 or goal.shape[0] == 1:
            goal = goal.reshape(1, -1).expand(e, -1)
        if goal.shape[0] != e:
            raise ValueError(f"goal has {goal.shape[0]} rows for {e} problems")
        if prev_plan is not None:
            if prev_plan.ndim != 3 or prev_plan.shape[0] != e or prev_plan.shape[-1] != a_dim:
                raise ValueError(
                    f"prev_plan must have shape [{e}, H', {a_dim}], got {list(prev_plan.shape)}"
                )
            mean0 = shift_plan(prev_plan.float(), shift, horizon, cfg.pad)
        else:
            mean0 = z.new_zeros((e, horizon, a_dim), dtype=torch.float32)
        mean0 = env.project_action(mean0.to(z.device))
        gen = self.generator if generator is None else generator
        z, goal = z.float(), goal.float()

        if e == 0:  # no problems: an empty plan (sampling would have nothing to concatenate)
            empty = z.new_zeros(0)
            info = {"std": mean0.clone(), "min_cost": empty, "expected_cost": empty, "ess": empty}
            return (mean0, info) if return_info else mean0
        per_chunk = max(1, self.chunk_rows // cfg.num_samples)
        plans, infos = [], []
        for s in range(0, e, per_chunk):
            sl = slice(s, s + per_chunk)
            plan_c, info_c = self._optimize(z[sl], goal[sl], mean0[sl], gen)
            plans.append(plan_c)
            infos.append(info_c)
        plan = torch.cat(plans, 0)
        info = {k: torch.cat([i[k] for i in infos], 0) for k in infos[0]}
        if unbatched:
            plan = plan[0]
            info = {k: v[0] for k, v in info.items()}
        return (plan, info) if return_info else plan

    def weights(self, costs: torch.Tensor) -> torch.Tensor:
        """Sample weights ``[e, K]`` (rows sum to 1) of the costs ``[e, K]``: MPPI's softmax."""
        return mppi_weights(costs, self.config.temperature, self.config.top_k)

    def _optimize(
        self, z: torch.Tensor, goal: torch.Tensor, mean: torch.Tensor, gen: torch.Generator
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The iterations for one chunk of e problems: z [e, S], goal [e, D], mean [e, H, A]:
        sample around the mean, weigh the samples by their cost (:meth:`weights`), refit the
        mean and std to the weighted samples."""
        cfg, env = self.config, self.env
        e, horizon, a_dim = mean.shape
        k, n_iter = cfg.num_samples, cfg.iterations
        lo, hi = cfg.std_bounds
        std = torch.full_like(mean, cfg.init_std).clamp_(lo, hi)
        noise = torch.empty((e, n_iter, k, horizon, a_dim), device=mean.device)
        for j in range(e):  # problem by problem: batched == sequential single-problem calls
            noise[j].normal_(generator=gen)
        noise = colored_noise(noise, cfg.noise_beta, dim=-2)
        z_rows = z[:, None].expand(e, k, z.shape[-1]).reshape(e * k, -1)
        g_rows = goal[:, None].expand(e, k, goal.shape[-1]).reshape(e * k, -1)
        if cfg.cost == "discounted":
            step_w = cfg.discount ** torch.arange(horizon, device=mean.device, dtype=torch.float32)
        for i in range(n_iter):
            eps = std[:, None] * noise[:, i]
            actions = env.project_action(mean[:, None] + eps)  # [e, K, H, A]
            step_costs = env.imagine(
                z_rows,
                actions.reshape(e * k, horizon, a_dim),
                g_rows,
                chunk_size=self.chunk_rows,
                check_inputs=False,  # plan() checked z and goal once
            ).view(e, k, horizon)
            if cfg.cost == "sum":
                costs = step_costs.sum(-1)
            elif cfg.cost == "terminal":
                costs = step_costs[..., -1]
            else:
                costs = (step_costs * step_w).sum(-1)
            if cfg.control_cost:
                eps = actions - mean[:, None]
                ctrl = (mean[:, None] * eps / std[:, None].pow(2).clamp_min(1e-12)).sum((-1, -2))
                costs = costs + cfg.temperature * ctrl
            w = self.weights(costs)  # [e, K]
            new_mean = torch.einsum("ek,ekha->eha", w, actions)
            var = torch.einsum("ek,ekha->eha", w, (actions - new_mean[:, None]).pow(2))
            mean = env.project_action(new_mean)
            std = var.clamp_min(0).sqrt().clamp_(lo, hi)
        finite = torch.nan_to_num(costs, nan=math.inf)
        info = {
            "std": std,
            "min_cost": finite.amin(-1),
            "expected_cost": (w * torch.nan_to_num(costs, nan=0.0, posinf=0.0)).sum(-1),
            "ess": 1.0 / w.pow(2).sum(-1),
        }
        return mean, info

    # ------------------------------------------------------------------ TorchRL policy API
    def _plan_td(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        env = self.env
        state, goal = env.state_from_td(td)
        batch = td.batch_size
        if state.shape[:-1] != batch or goal.shape[:-1] != batch:
            raise ValueError(
                f"latent and goal_latent must have the td's batch dims {list(batch)}, got "
                f"{list(state.shape)} and {list(goal.shape)}"
            )
        state = state.reshape(-1, state.shape[-1])
        goal = goal.reshape(-1, goal.shape[-1])
        prev = td.get(self.plan_key, None)
        if prev is not None:
            prev = prev.reshape(-1, *prev.shape[len(batch) :])
            is_init = td.get("is_init", None)
            if is_init is not None:  # episodes that were just reset start without warm start
                prev = torch.where(is_init.reshape(-1, 1, 1), torch.zeros_like(prev), prev)
        plan = self.plan(state, goal, prev_plan=prev, shift=self.shift)
        plan = plan.reshape(*batch, *plan.shape[1:])
        return plan[..., 0, :], plan

    def planning(self, td: TensorDictBase) -> torch.Tensor:
        """First action of the plan for every problem of ``td`` (``[*B, A]``)."""
        return self._plan_td(td)[0]

    def forward(
        self,
        tensordict: TensorDictBase,
        tensordict_out: TensorDictBase | None = None,
        **kwargs,
    ) -> TensorDictBase:
        """Write ``action_key`` ``[*B, A]`` and ``plan_key`` ``[*B, H, A]`` into the td."""
        if "params" in kwargs or "vmap" in kwargs:
            raise ValueError("MPPIPlanner does not support functional calls (params / vmap)")
        action, plan = self._plan_td(tensordict)
        action = self.action_spec.project(action)
        out = tensordict if tensordict_out is None else tensordict_out
        out.set(self.action_key, action)
        out.set(self.plan_key, plan)
        return out


class CEMPlanner(MPPIPlanner):
    """The cross-entropy method over a :class:`~torchrl_jepa.envs.latent.LatentGoalEnv`: each
    iteration refits the Gaussian over action sequences to the ``num_elites`` lowest-cost
    samples (equal weights), where MPPI softmax-weighs all of them.

    Everything else is :class:`MPPIPlanner`'s: the config (``temperature``, ``top_k`` and
    ``control_cost`` are unused), the sampling, warm start, chunking and the TorchRL policy API.
    CEM is usually run with several iterations (``iterations=3`` or more).

    Args:
        env, config, seed, generator, action_key, plan_key, shift, **overrides: as
            :class:`MPPIPlanner`.
        num_elites: samples kept per iteration (default: the config's ``num_elites`` if it is a
            :class:`~torchrl_jepa.planners.config.CEMConfig`, else 10 % of ``num_samples``, at
            least 1).
    """

    def __init__(self, env: LatentGoalEnv, config=None, *, num_elites: int | None = None, **kwargs):
        super().__init__(env, config, **kwargs)
        if num_elites is None:
            num_elites = getattr(self.config, "num_elites", None)
        k = self.config.num_samples
        num_elites = max(1, k // 10) if num_elites is None else num_elites
        if (
            isinstance(num_elites, bool)
            or not isinstance(num_elites, int)
            or not 1 <= num_elites <= k
        ):
            raise ValueError(
                f"num_elites must be an int in [1, num_samples = {k}], got {num_elites!r}"
            )
        self.num_elites = num_elites

    def weights(self, costs: torch.Tensor) -> torch.Tensor:
        """``1 / num_elites`` on the ``num_elites`` lowest (non-NaN) costs of each row, else 0."""
        c = torch.nan_to_num(costs.float(), nan=math.inf)
        elites = c.topk(self.num_elites, dim=-1, largest=False).indices
        w = torch.zeros_like(c).scatter_(-1, elites, 1.0 / self.num_elites)
        return w
