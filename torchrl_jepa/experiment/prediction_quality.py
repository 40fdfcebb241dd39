"""How right a learned predictor is where the planner reads it, without planning.

MPPI ranks candidate action sequences by the summed planning distance of their imagined states
to the goal, ``C = sum_t d(ẑ_t, z_g)``. This module runs candidate sequences on the true
dynamics (:meth:`Task.prediction_rollouts <torchrl_jepa.tasks.Task.prediction_rollouts>`),
encodes the states they visit, rolls the predictor open-loop over the same actions and compares
the two in the planning distance's space:

* ``error[t]``: mean ``d(ẑ_t, z_t)``, the predictor's error after ``t + 1`` steps, beside
  ``displacement[t]``: mean ``d(z_0, z_t)``, how far the true state has moved; their ratio at the
  last step is ``relative_error`` (0: exact, ~1: no better than standing still);
* ``cost_spearman``: per problem, the Spearman correlation over its K candidates of the predicted
  cost against the cost of the true states (row (c) of the ladder's cost), then the mean: whether
  the predictor orders the candidates as the truth would;
* ``choice_rank``: per problem, the rank among the true costs (0 the best, 1 the worst) of the
  candidate the predicted cost picks, then the mean;
* ``one_step``: the predictor's error from the *true* state, ``d(P(z_t, a_t), z_{t+1})``, beside
  the true step ``d(z_t, z_{t+1})``, over all steps and, where the task labels its steps (the
  Wall: ``free``, stopped by the ``border``, stopped by the ``wall``, through the ``door``), per
  kind of step: whether the predictor knows what the layout does to a step, not only how a free
  step moves (``relative``: the kind's error over the mean free step).

Measured on the data's layouts (``train``) and on the evaluation's (``eval``): on a held-out
split their difference is the predictor's generalisation gap. No episode noise enters: one
number per run that tells predictor variants apart where 50 planning episodes cannot.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from torchrl_jepa.metrics import spearman
from torchrl_jepa.tasks import Task
from torchrl_jepa.tasks.base import Distance, Encode

SPLITS = ("train", "eval")


@torch.no_grad()
def rollout_quality(
    z: torch.Tensor,
    z_goal: torch.Tensor,
    actions: torch.Tensor,
    predictor: nn.Module,
    distance: Distance,
    step_kind: torch.Tensor | None = None,
    kind_names: tuple[str, ...] = (),
) -> dict[str, Any]:
    """The measures of the module docstring for true latents and their actions.

    Args:
        z: float ``[n, K, T + 1, D]``, the encoded true states of K candidates per problem.
        z_goal: float ``[n, D]``, the problems' encoded goals.
        actions: float ``[n, K, T, A]``, the candidates' actions.
        predictor: ``P(z [..., D], a [..., A]) -> z_next [..., D]``.
        distance: the planning distance, ``d(x [..., D], y [..., D]) -> [...]``.
        step_kind: long ``[n, K, T]``, what each true step did (indices into ``kind_names``);
            None: ``one_step`` over all steps only.
        kind_names: the step kinds' names; the first is the free step.
    """
    if z.ndim != 4 or actions.ndim != 4 or z.shape[:2] != actions.shape[:2]:
        raise ValueError(
            f"z must have shape [n, K, T + 1, D] and actions [n, K, T, A] with the same n, K,"
            f" got z {list(z.shape)} and actions {list(actions.shape)}"
        )
    n, k, frames, dim = z.shape
    if frames != actions.shape[2] + 1:
        raise ValueError(
            f"z must hold T + 1 = {actions.shape[2] + 1} states per candidate, got {frames}"
        )
    if k < 2:
        raise ValueError(f"ranking the candidates needs K >= 2 of them, got {k}")
    if z_goal.shape != (n, dim):
        raise ValueError(f"z_goal must have shape [{n}, {dim}], got {list(z_goal.shape)}")
    if step_kind is not None and step_kind.shape != actions.shape[:3]:
        raise ValueError(
            f"step_kind must have shape {list(actions.shape[:3])} (one per step), got"
            f" {list(step_kind.shape)}"
        )
    if step_kind is not None and not kind_names:
        raise ValueError("step_kind needs kind_names (the first one the free step)")
    predicted, state = [], z[:, :, 0]
    for t in range(actions.shape[2]):
        state = predictor(state, actions[:, :, t])
        predicted.append(state)
    z_hat, z_true = torch.stack(predicted, 2), z[:, :, 1:]
    error = distance(z_hat, z_true).float()  # [n, K, T]
    displacement = distance(z[:, :, :1], z_true).float()
    goal = z_goal[:, None, None]
    cost_pred = distance(z_hat, goal).float().sum(-1)  # [n, K]
    cost_true = distance(z_true, goal).float().sum(-1)
    rho = [spearman(cost_pred[i], cost_true[i]) for i in range(n)]
    picked = cost_true.gather(1, cost_pred.argmin(1, keepdim=True))
    choice_rank = (cost_true < picked).float().sum(1) / (k - 1)
    err, disp = error.mean((0, 1)), displacement.mean((0, 1))
    one_step = _one_step(z, actions, predictor, distance, step_kind, kind_names)
    return {
        "error": err.tolist(),
        "displacement": disp.tolist(),
        "error_first": float(err[0]),
        "error_last": float(err[-1]),
        "displacement_last": float(disp[-1]),
        "relative_error": float(err[-1] / disp[-1].clamp_min(1e-12)),
        "cost_spearman": sum(rho) / n,
        "choice_rank": float(choice_rank.mean()),
        "one_step": one_step,
    }


def _one_step(
    z: torch.Tensor,
    actions: torch.Tensor,
    predictor: nn.Module,
    distance: Distance,
    step_kind: torch.Tensor | None,
    kind_names: tuple[str, ...],
) -> dict[str, Any]:
    """``one_step`` of the module docstring: the error of one step from each true state."""
    before, after = z[:, :, :-1], z[:, :, 1:]
    error = distance(predictor(before, actions), after).float()  # [n, K, T]
    step = distance(before, after).float()
    out: dict[str, Any] = {"error": float(error.mean()), "displacement": float(step.mean())}
    if step_kind is None:
        return out
    step_kind = step_kind.to(error.device)
    free = step[step_kind == 0]
    free_step = float(free.mean()) if free.numel() else None
    for code, name in enumerate(kind_names):
        mask = step_kind == code
        count = int(mask.sum())
        kind_error = float(error[mask].mean()) if count else None
        out[name] = {
            "count": count,
            "error": kind_error,
            "displacement": float(step[mask].mean()) if count else None,
            "relative": (None if kind_error is None or not free_step else kind_error / free_step),
        }
    return out


@torch.no_grad()
def prediction_quality(
    task: Task,
    encode: Encode,
    predictor: nn.Module,
    distance: Distance,
    *,
    problems: int = 16,
    candidates: int = 16,
    horizon: int = 32,
    seed: int = 0,
    splits: tuple[str, ...] = SPLITS,
    action_std: float | None = None,
    chunk: int = 512,
) -> dict[str, Any]:
    """:func:`rollout_quality` on the task's rollouts of each split (``{}`` for a task without
    rollouts), with the sizes it was measured at.

    Args:
        task: the run's task; its rollouts start from ``problems`` problems of each split.
        encode: the trained encoder, ``(*task.encoder_args(frames)) -> z [B, D]``.
        predictor: the trained predictor (put in eval mode here).
        distance: the planning distance.
        candidates: K action sequences per problem; horizon: T steps each (the planner's H).
        seed: the rollouts' seed (the same problems and actions for every run; the i-th split
            draws with ``seed + i``).
        action_std: None: the candidates act like the offline data; a std: independent
            Gaussian actions clipped to the bound, like MPPI's samples (its ``init_std``).
        chunk: frames encoded at once.
    """
    for name, value in (("problems", problems), ("candidates", candidates), ("horizon", horizon)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    if unknown := set(splits) - set(SPLITS):
        raise ValueError(f"splits must be among {list(SPLITS)}, got {sorted(unknown)}")
    predictor.eval()
    out: dict[str, Any] = {
        "problems": problems,
        "candidates": candidates,
        "horizon": horizon,
        "actions": "data" if action_std is None else f"gaussian std {action_std:g}",
    }
    for i, split in enumerate(splits):  # each split its own draw (one pool: two samples)
        try:
            rollouts = task.prediction_rollouts(
                split, problems, candidates, horizon, seed + i, action_std
            )
        except NotImplementedError:
            return {}
        frames = rollouts.frames.reshape(-1)
        z = torch.cat(
            [
                encode(*task.encoder_args(frames[i : i + chunk])).float()
                for i in range(0, len(frames), chunk)
            ]
        )
        z = z.reshape(*rollouts.frames.batch_size, -1)
        z_goal = encode(*task.encoder_args(rollouts.goals)).float()
        actions = rollouts.actions.to(z.device)
        out[split] = rollout_quality(
            z, z_goal, actions, predictor, distance, rollouts.step_kind, rollouts.kind_names
        )
    return out
