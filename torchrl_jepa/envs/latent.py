"""Imagined goal-reaching in latent space: :class:`LatentGoalEnv`, a TorchRL model-based env.

The state of one planning problem is the latent ``z`` (``"latent"``, ``[..., D]``), optional
proprioception (``"proprio"``, ``[..., P]``) and the goal latent ``z_g`` (``"goal_latent"``,
``[..., D]``). One step applies the predictor and pays the planning distance to the goal::

    s_{t+1} = P(s_t, a_t)                  s = z, or cat(z, proprio) when proprio_dim > 0
    reward  = -d(z_{t+1}, z_g)             d = EuclideanDistance, IQE or SquaredDistance

With ``proprio_dim = P > 0`` the predictor works on the ``D + P`` state vector (it predicts the
proprioception too, as PLDM's maze predictor does) and the distance sees only the first ``D``
entries.

Batching: the env itself has ``batch_size=[]`` (TorchRL's planners require it) and plans any number
of problems through the batch dims of the input TensorDict. ``any_done`` / ``maybe_reset`` are
overridden as in ``DreamerEnv`` (imagined episodes never end), so rollouts pay no per-step
``done.any()`` or partial resets.

Fast path: :meth:`LatentGoalEnv.imagine` rolls ``N`` action sequences through the predictor and
returns the per-step distances ``[N, H]`` without any TensorDict in the loop, in row chunks, under
``torch.no_grad``; :class:`torchrl_jepa.planners.mppi.MPPIPlanner` uses it. Euclidean and squared
distances are evaluated there with two fused kernels per step (equal to the modules up to float
rounding); other distances are called once per block of steps. ``_step`` uses the same predictor,
distance module and action projection, so ``env.rollout`` and ``imagine`` agree.

Actions are in the real env's units (pixels per step for Wall). ``action_bound`` is the bound of
the action *norm* (``action_norm="l2"``, Wall and PLDM's maze) or of each coordinate
(``action_norm="inf"``). The action spec is ``Bounded(-m, m)`` per coordinate; actions outside the
norm ball are rescaled onto it by :meth:`project_action` in ``_step`` (as the Wall simulator does).

bf16: ``predictor_dtype=torch.bfloat16`` keeps a bf16 *copy* of the predictor for imagination (about
3x faster on CPUs with AMX, see the CPU-budget notes); distances stay in float32. The copy is a
snapshot: call :meth:`sync_planning_predictor` after the predictor's weights change.
"""

from __future__ import annotations

import copy

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_jepa.checks import check_finite
from torchrl_jepa.models.distances import EuclideanDistance, SquaredDistance

__all__ = ["ACTION_NORMS", "LatentGoalEnv", "project_actions"]

ACTION_NORMS = ("l2", "inf")


def project_actions(actions: torch.Tensor, bound: float, norm: str = "l2") -> torch.Tensor:
    """Project ``actions [..., A]`` onto the action set.

    ``norm="l2"``: rescale vectors whose L2 norm exceeds ``bound`` onto the sphere (direction kept).
    ``norm="inf"``: clamp every coordinate to ``[-bound, bound]``.
    """
    if norm == "l2":
        n = torch.linalg.vector_norm(actions, dim=-1, keepdim=True)
        return actions * (bound / n.clamp_min(bound))
    if norm == "inf":
        return actions.clamp(-bound, bound)
    raise ValueError(f"unknown action norm {norm!r}; valid: {ACTION_NORMS}")


def _euclidean_into(x: torch.Tensor, y: torch.Tensor, out: torch.Tensor) -> None:
    torch.linalg.vector_norm(x - y, dim=-1, out=out)


def _squared_into(x: torch.Tensor, y: torch.Tensor, out: torch.Tensor) -> None:
    torch.linalg.vector_norm(x - y, dim=-1, out=out)
    out.square_()


#: Distances that ``imagine`` evaluates with two fused kernels per step (same values as the
#: modules up to float rounding; ``_step`` always calls the module itself).
_FAST_DISTANCES = {EuclideanDistance: _euclidean_into, SquaredDistance: _squared_into}


def _shape(t: torch.Tensor) -> list[int]:
    return list(t.shape)


#: ``check_finite`` names and hints of the env's inputs (shared with the planner).
GOAL_NAME = 'goal latent "goal_latent"'
LATENT_NAME = 'current latent "latent"'
PROPRIO_NAME = 'proprioception "proprio"'
NONFINITE_HINT = (
    "check the encoder's input frames and weights (or, in a rollout, the predictor's outputs); "
    "a NaN latent gives meaningless plans and NaN rewards"
)


def check_floating(name: str, t: torch.Tensor) -> None:
    """Latents are real vectors: an integer or boolean tensor is refused, not cast (float64
    ones are computed in float32)."""
    if not t.is_floating_point():
        raise TypeError(f"{name} must be a floating-point tensor, got {t.dtype}")


def state_name(proprio_dim: int, what: str = "current") -> str:
    """Name of a predictor state ``[..., S]`` in error messages, with its tensordict key(s)."""
    if proprio_dim:
        return f'{what} state "latent" + "proprio"'
    return f'{what} latent "latent"'


#: Rows imagined per chunk by default, per device type. On a CPU, chunks of 2000-4000 rows keep
#: the predictor's activations in cache (``benchmarks/bench_planner.py --chunk-size``); on a GPU,
#: fewer and larger kernels pay: 131072 rows hold 50 problems x 2000 samples (the paper's Wall K)
#: in one chunk (the imagined latents of a step take 256 MiB in float32).
DEFAULT_CHUNK_ROWS = {"cpu": 4096, "cuda": 131072}


def default_chunk_size(device: torch.device | str) -> int:
    """Rows per :meth:`LatentGoalEnv.imagine` chunk when none is given, for ``device``'s type."""
    return DEFAULT_CHUNK_ROWS.get(torch.device(device).type, DEFAULT_CHUNK_ROWS["cpu"])


class LatentGoalEnv(ModelBasedEnvBase):
    """Goal-reaching in a JEPA latent space, driven by a predictor and a planning distance.

    Args:
        predictor: ``P(s [..., S], a [..., A]) -> s_next [..., S]`` with ``S = latent_dim +
            proprio_dim``, e.g. :class:`torchrl_jepa.models.predictor.Predictor`.
        distance: planning distance ``d(x [..., D], y [..., D]) -> [...]`` (from, to), broadcasting
            over leading dims (``imagine`` calls it on ``[N, T, D]`` against ``[N, 1, D]``), e.g.
            ``EuclideanDistance()``, ``IQE(...)`` or ``SquaredDistance()`` (prediction-only
            approaches).
        latent_dim: D, size of ``"latent"`` and ``"goal_latent"``.
        action_dim: A.
        action_bound: the action bound ``m`` in env units (Wall WS: 1.8 px, WB: 3.6 px).
        action_norm: ``"l2"`` (``||a||_2 <= m``) or ``"inf"`` (``|a_i| <= m``).
        proprio_dim: P, size of the optional ``"proprio"`` key (0: none).
        device: device of the env and of its inputs.
        predictor_dtype: ``None`` (use ``predictor`` itself) or a dtype such as ``torch.bfloat16``
            for a planning copy of the predictor.
        chunk_size: default number of rows per chunk in :meth:`imagine` (``None``:
            :func:`default_chunk_size` of ``device``).

    Keys: ``"latent"`` [D], ``"goal_latent"`` [D] (and ``"proprio"`` [P]) are in both the
    observation and the state spec; ``"action"`` is ``Bounded(-m, m, (A,))``; ``"reward"`` [1];
    ``"done"`` / ``"terminated"`` [1] are always False.

    Example:
        >>> from torchrl_jepa.models.predictor import Predictor
        >>> from torchrl_jepa.models.distances import EuclideanDistance
        >>> env = LatentGoalEnv(Predictor(64, 2, (128,)), EuclideanDistance(), 64, action_bound=1.8)
        >>> td = env.reset(TensorDict({"latent": torch.randn(5, 64),
        ...                            "goal_latent": torch.randn(5, 64)}, [5]))
        >>> env.rollout(3, tensordict=td)["next", "reward"].shape
        torch.Size([5, 3, 1])
    """

    #: For distances without a fused kernel: size (in floats) of the buffer of predicted latents
    #: whose distances ``imagine`` computes in one call (32 MiB: 8 steps of 2000 x 512 latents).
    distance_block_elems: int = 2**23

    def __init__(
        self,
        predictor: nn.Module,
        distance: nn.Module,
        latent_dim: int,
        action_dim: int = 2,
        action_bound: float = 1.0,
        action_norm: str = "l2",
        proprio_dim: int = 0,
        device: torch.device | str = "cpu",
        predictor_dtype: torch.dtype | None = None,
        chunk_size: int | None = None,
    ) -> None:
        if latent_dim < 1:
            raise ValueError(f"latent_dim must be >= 1, got {latent_dim}")
        if action_dim < 1:
            raise ValueError(f"action_dim must be >= 1, got {action_dim}")
        if proprio_dim < 0:
            raise ValueError(f"proprio_dim must be >= 0, got {proprio_dim}")
        if not action_bound > 0:
            raise ValueError(f"action_bound must be > 0, got {action_bound}")
        if action_norm not in ACTION_NORMS:
            raise ValueError(f"action_norm must be one of {ACTION_NORMS}, got {action_norm!r}")
        if chunk_size is not None and chunk_size < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        world_model = TensorDictModule(predictor, in_keys=["latent", "action"], out_keys=["latent"])
        super().__init__(world_model, device=device, batch_size=torch.Size([]))
        self.distance = distance.to(self.device)
        self.latent_dim = int(latent_dim)
        self.action_dim = int(action_dim)
        self.proprio_dim = int(proprio_dim)
        self.action_bound = float(action_bound)
        self.action_norm = action_norm
        self.chunk_size = default_chunk_size(self.device) if chunk_size is None else int(chunk_size)

        obs = {
            "latent": Unbounded((self.latent_dim,), device=self.device),
            "goal_latent": Unbounded((self.latent_dim,), device=self.device),
        }
        if self.proprio_dim:
            obs["proprio"] = Unbounded((self.proprio_dim,), device=self.device)
        self.observation_spec = Composite(obs, device=self.device)
        self.state_spec = Composite({k: v.clone() for k, v in obs.items()}, device=self.device)
        m = self.action_bound
        self.action_spec = Bounded(-m, m, (self.action_dim,), device=self.device)
        self.reward_spec = Unbounded((1,), device=self.device)
        self._predictor_dtype: torch.dtype | None = None
        self.set_predictor_dtype(predictor_dtype)

    # ------------------------------------------------------------------ predictor handling
    @property
    def predictor(self) -> nn.Module:
        """The (trainable, float32) predictor module."""
        return self.world_model.module

    @property
    def state_dim(self) -> int:
        """Size of the predictor state: ``latent_dim + proprio_dim``."""
        return self.latent_dim + self.proprio_dim

    @property
    def predictor_dtype(self) -> torch.dtype | None:
        """dtype of the planning copy of the predictor (``None``: the predictor itself)."""
        return self._predictor_dtype

    @property
    def planning_predictor(self) -> nn.Module:
        """The module used by :meth:`imagine` and ``_step``."""
        pp = self.__dict__.get("_planning_predictor")
        return self.predictor if pp is None else pp

    def set_predictor_dtype(self, dtype: torch.dtype | None) -> None:
        """Plan with a ``dtype`` copy of the predictor (``None``: plan with the predictor itself)."""
        if dtype is not None and not dtype.is_floating_point:
            raise ValueError(f"predictor_dtype must be a floating dtype, got {dtype}")
        self._predictor_dtype = dtype
        self.sync_planning_predictor()

    def sync_planning_predictor(self) -> None:
        """Re-copy the predictor's current weights into the low-precision planning copy.

        The copy is kept outside the module tree: it is in neither ``parameters()`` nor
        ``state_dict()``.
        """
        if self._predictor_dtype is None:
            self.__dict__["_planning_predictor"] = None
            return
        pp = copy.deepcopy(self.predictor).to(device=self.device, dtype=self._predictor_dtype)
        pp.requires_grad_(False)
        pp.train(self.predictor.training)
        self.__dict__["_planning_predictor"] = pp

    def to(self, device) -> LatentGoalEnv:
        """Move the env (and rebuild the planning copy of the predictor on the new device)."""
        out = super().to(device)
        if getattr(self, "_predictor_dtype", None) is not None:
            self.sync_planning_predictor()
        return out

    def _predict(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """One predictor step in the planning dtype; returns float32 ``[..., S]``."""
        dtype = self._predictor_dtype
        if dtype is not None:
            state, action = state.to(dtype), action.to(dtype)  # no-ops when already cast
        return self.planning_predictor(state, action).float()

    def _check_prediction(self, state: torch.Tensor, out: torch.Tensor) -> None:
        """Name the predictor when its output is not a state (checked once per call, off the
        per-step path)."""
        if out.shape != state.shape:
            raise ValueError(
                f"the predictor {type(self.predictor).__name__}(state {_shape(state)}, action)"
                f" must return the state's shape {_shape(state)} (latent_dim {self.latent_dim}"
                f" + proprio_dim {self.proprio_dim}), got {_shape(out)}"
            )

    def project_action(self, action: torch.Tensor) -> torch.Tensor:
        """Project ``action [..., A]`` onto the env's action set (norm ball or box)."""
        return project_actions(action, self.action_bound, self.action_norm)

    # ------------------------------------------------------------------ validation
    def _check_last(self, name: str, t: torch.Tensor, size: int) -> None:
        if t.ndim < 1 or t.shape[-1] != size:
            raise ValueError(f"{name} must have shape [..., {size}], got {_shape(t)}")

    def state_from_td(self, td: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """Read and validate ``(state [*B, S], goal [*B, D])`` from the td's keys.

        Raises ``KeyError`` for a missing key and ``ValueError`` for a wrong last dim or a NaN /
        inf entry (naming the key and the batch rows).
        """
        latent = td.get("latent", None)
        goal = td.get("goal_latent", None)
        if latent is None or goal is None:
            raise KeyError(
                "LatentGoalEnv needs 'latent' and 'goal_latent' in the tensordict, got keys "
                f"{sorted(str(k) for k in td.keys())}"
            )
        self._check_last("latent", latent, self.latent_dim)
        self._check_last("goal_latent", goal, self.latent_dim)
        check_floating("latent", latent)
        check_floating("goal_latent", goal)
        check_finite(latent, LATENT_NAME, NONFINITE_HINT)
        check_finite(goal, GOAL_NAME, NONFINITE_HINT)
        if self.proprio_dim:
            proprio = td.get("proprio", None)
            if proprio is None:
                raise KeyError(f"proprio_dim={self.proprio_dim}: 'proprio' is missing")
            self._check_last("proprio", proprio, self.proprio_dim)
            check_finite(proprio, PROPRIO_NAME, NONFINITE_HINT)
            latent = torch.cat([latent, proprio.to(latent.dtype)], dim=-1)
        return latent, goal

    # ------------------------------------------------------------------ EnvBase API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Start imagined episodes from the td's ``latent`` / ``goal_latent`` (and ``proprio``).

        Without a td (or with an empty one) random states are drawn from ``state_spec`` (what
        ``check_env_specs`` does). A td with a latent but no goal raises a ``KeyError``.
        """
        keys = ["latent", "goal_latent"] + (["proprio"] if self.proprio_dim else [])
        if tensordict is None or not any(k in tensordict.keys() for k in keys):
            shape = self.batch_size if tensordict is None else tensordict.batch_size
            out = self.state_spec.rand(shape)
        else:
            self.state_from_td(tensordict)  # validates presence and shapes
            out = tensordict.select(*keys).clone()
        flag = torch.zeros((*out.batch_size, 1), dtype=torch.bool, device=self.device)
        out.set("done", flag)
        out.set("terminated", flag.clone())
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        state, goal = self.state_from_td(tensordict)
        action = tensordict.get("action")
        self._check_last("action", action, self.action_dim)
        nxt = self._predict(state, self.project_action(action))
        self._check_prediction(state, nxt)
        z = nxt[..., : self.latent_dim]
        reward = -self.distance(z, goal).float().unsqueeze(-1)
        flag = torch.zeros((*tensordict.batch_size, 1), dtype=torch.bool, device=self.device)
        out = {
            "latent": z,
            "goal_latent": goal,
            "reward": reward,
            "done": flag,
            "terminated": flag.clone(),
        }
        if self.proprio_dim:
            out["proprio"] = nxt[..., self.latent_dim :]
        return TensorDict(out, batch_size=tensordict.batch_size, device=self.device)

    def _set_seed(self, seed: int | None) -> None:
        """Imagination is deterministic; nothing to seed (the planner owns its generator)."""

    def any_done(self, tensordict: TensorDictBase) -> bool:
        """Imagined episodes never end: no ``done.any()`` (and no device sync) per step."""
        return False

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """No partial resets in imagination."""
        return tensordict

    # ------------------------------------------------------------------ fused fast path
    @torch.no_grad()
    def imagine(
        self,
        z0: torch.Tensor,
        actions: torch.Tensor,
        goal: torch.Tensor,
        chunk_size: int | None = None,
        *,
        check_inputs: bool = True,
    ) -> torch.Tensor:
        """Per-step goal distances of open-loop predictor rollouts (no TensorDict, no autograd).

        Args:
            z0: float [N, S] start states (``S = latent_dim + proprio_dim``).
            actions: float [N, H, A] action sequences, already inside the action set (the
                planner projects them; ``imagine`` does not).
            goal: float [N, D] goal latents (or [1, D] / [D], broadcast to all rows).
            chunk_size: rows per chunk (default: ``self.chunk_size``); chunks of 2000-4000 rows
                are fastest with a bf16 predictor on CPU.
            check_inputs: raise a ``ValueError`` for a NaN / inf in ``z0`` or ``goal`` (one
                ``isfinite`` pass each); the planner, which checked its inputs once, skips it.

        Returns:
            float32 [N, H]: ``costs[n, t] = d(z_{t+1}[n], goal[n])``, equal to ``-reward`` of
            ``_step`` along the same actions.
        """
        if z0.ndim != 2 or z0.shape[-1] != self.state_dim:
            raise ValueError(f"z0 must have shape [N, {self.state_dim}], got {_shape(z0)}")
        n = z0.shape[0]
        if actions.ndim != 3 or actions.shape[0] != n or actions.shape[-1] != self.action_dim:
            raise ValueError(
                f"actions must have shape [{n}, H, {self.action_dim}], got {_shape(actions)}"
            )
        if goal.ndim == 1:
            goal = goal[None]
        goal = goal.float()
        if goal.ndim != 2 or goal.shape[-1] != self.latent_dim or goal.shape[0] not in (1, n):
            raise ValueError(
                f"goal must have shape [{n}, {self.latent_dim}] (or [1, {self.latent_dim}]), "
                f"got {_shape(goal)}"
            )
        if check_inputs:
            check_finite(z0, state_name(self.proprio_dim, "start") + " (z0)", NONFINITE_HINT)
            check_finite(goal, GOAL_NAME, NONFINITE_HINT)
        chunk = self.chunk_size if chunk_size is None else int(chunk_size)
        if chunk < 1:
            raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
        horizon = actions.shape[1]
        d, dtype = self.latent_dim, self._predictor_dtype
        fast = _FAST_DISTANCES.get(type(self.distance))
        # fast distances: per step, on the freshly predicted (cache-hot) latents, written into a
        # time-major buffer; other distances: once per block of steps (few large calls)
        costs_t = torch.empty(horizon, n, dtype=torch.float32, device=z0.device)
        if n and horizon:  # one row, one step: the predictor returns states (named if not)
            self._check_prediction(z0[:1], self._predict(z0[:1], actions[:1, 0]))
        for s in range(0, n, chunk):
            z = z0[s : s + chunk]
            rows = z.shape[0]
            a = actions[s : s + chunk]
            if dtype is not None:
                a = a.to(dtype)  # cast once, not once per step
            g = goal if goal.shape[0] == 1 else goal[s : s + chunk]
            if fast is not None:
                for t in range(horizon):
                    z = self._predict(z, a[:, t])
                    fast(z[:, :d], g, out=costs_t[t, s : s + rows])
                continue
            block = max(1, min(horizon, self.distance_block_elems // max(1, rows * d)))
            zbuf = torch.empty(block, rows, d, dtype=torch.float32, device=z0.device)
            for t0 in range(0, horizon, block):
                b = min(block, horizon - t0)
                for j in range(b):
                    z = self._predict(z, a[:, t0 + j])
                    zbuf[j] = z[:, :d]
                costs_t[t0 : t0 + b, s : s + rows] = self.distance(zbuf[:b], g[None])
        return costs_t.t().contiguous()
