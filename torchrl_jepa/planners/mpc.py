"""Closed-loop MPC evaluation of a world model on a task's real (batched) environment.

Each replanning step encodes the current observations of E episodes at once (the task's encoder
inputs: with the velocity for the Maze, a goal's at rest), plans with
:meth:`MPPIPlanner.plan` (horizon ``min(H, steps left)``, warm-started from the previous plan
shifted by the executed steps), executes the first ``replan_every`` actions, and repeats until
success or the time limit.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from torchrl_jepa.metrics import wilson_interval
from torchrl_jepa.planners.mppi import MPPIPlanner


class EvaluationTask(Protocol):
    """What :func:`evaluate` needs of a task (a :class:`~torchrl_jepa.tasks.Task` has it; the
    planners sit below the tasks and never import them)."""

    episode_length: int

    @property
    def label(self) -> str:
        """The task's name and variant (the progress bar's)."""

    def evaluation_problems(self, episodes: int, seed: int) -> Any:
        """Problems with ``len``, slicing and ``layouts`` / ``goal`` tensors."""

    def make_env(self, problems: Any, episode_length: int | None, device: Any, seed: int | None):
        """A batched env of one episode per problem."""

    def reset(self, env: Any, problems: Any) -> TensorDict: ...

    def encoder_args(self, td: TensorDict, key: str = "pixels") -> tuple[torch.Tensor, ...]: ...


@dataclass
class MPCResult:
    """Outcome of an evaluation.

    Attributes:
        success: bool [E]; steps_to_success: long [E] (-1 on failure); final_distance: float [E]
            (pixels for Wall, cells for Maze; at success or at the time limit); positions: float
            [E, T+1, 2] (frozen after success); layouts: long [E, 2] (Wall ``(wall_x, door_y)``)
            or bool [E, 4, 4] (Maze open cells); goals: float [E, 2];
        plan_seconds: total time spent encoding and planning; planner_calls: number of calls;
        solvable: bool [E], whether each episode's goal could be reached (the env's
            ``solvable``, e.g. a Wall door closed between start and goal), or None where every
            episode could (the env has no such flag).
    """

    success: torch.Tensor
    steps_to_success: torch.Tensor
    final_distance: torch.Tensor
    positions: torch.Tensor
    layouts: torch.Tensor
    goals: torch.Tensor
    plan_seconds: float
    planner_calls: int
    episode_steps: int
    extra: dict = field(default_factory=dict)
    solvable: torch.Tensor | None = None

    def metrics(self) -> dict[str, float]:
        """Success rate with its 95 % Wilson interval, mean final distance, steps to success and
        planning seconds per (episode) step; with :attr:`solvable`, also ``solvable_fraction``
        and ``success_rate_solvable`` (over the solvable episodes; None if there are none)."""
        n, k = len(self.success), int(self.success.sum())
        lo, hi = wilson_interval(k, n)
        steps = self.steps_to_success[self.success].float()
        executed = torch.where(
            self.success, self.steps_to_success, torch.tensor(self.episode_steps)
        ).sum()
        out = {
            "success_rate": k / n,
            "success_ci95_low": lo,
            "success_ci95_high": hi,
            "episodes": n,
            "mean_final_distance": float(self.final_distance.mean()),
            "mean_steps_to_success": float(steps.mean()) if k else None,
            "plan_seconds_per_step": self.plan_seconds / max(1, int(executed)),
            "planner_calls": self.planner_calls,
        }
        if self.solvable is not None:
            m = int(self.solvable.sum())
            out["solvable_fraction"] = m / n
            out["success_rate_solvable"] = (
                int((self.success & self.solvable).sum()) / m if m else None
            )
        return out


def _replan(task, td, z_goal, done, encode, planner, steps_left, plan, shift) -> torch.Tensor:
    """The plans [E, H, A] of one replanning step, encoded and planned for the episodes still
    running only (a finished episode's plan is zeros: it stays where it is)."""
    horizon = min(planner.horizon, steps_left)
    if not done.any():
        z = encode(*task.encoder_args(td))
        return planner.plan(z, z_goal, horizon=horizon, prev_plan=plan, shift=shift)
    running = (~done).nonzero().squeeze(1)
    z = encode(*task.encoder_args(td[running]))
    rows = running.to(z_goal.device)
    part = planner.plan(
        z,
        z_goal[rows],
        horizon=horizon,
        prev_plan=None if plan is None else plan[rows],
        shift=shift,
    )
    full = part.new_zeros(done.shape[0], *part.shape[1:])
    full[rows] = part
    return full


def _run_episodes(task, env, td, goal, encode, planner, steps, replan_every, bar) -> dict:
    """The closed loop over one chunk of episodes of a batched env, from its reset ``td``."""
    e = td.batch_size[0]
    z_goal = encode(*task.encoder_args(td, "goal_pixels"))
    done = torch.zeros(e, dtype=torch.bool, device=td["position"].device)
    first = torch.full((e,), -1, dtype=torch.long, device=done.device)
    positions = [td["position"].clone()]
    plan, plan_seconds, calls = None, 0.0, 0
    for t in range(steps):
        if t % replan_every == 0:
            tic = time.perf_counter()
            plan = _replan(task, td, z_goal, done, encode, planner, steps - t, plan, replan_every)
            env_plan = plan.to(done.device)  # the planner's device -> the simulator's (syncs)
            plan_seconds += time.perf_counter() - tic
            calls += 1
        k = t % replan_every
        action = env_plan[:, k] if k < plan.shape[1] else torch.zeros_like(env_plan[:, 0])
        action = torch.where(done[:, None], torch.zeros_like(action), action)  # finished: stay
        td = env.step(td.set("action", action))["next"]
        hit = td["is_success"].reshape(-1) & ~done
        first[hit] = t + 1
        # a finished episode stays where it succeeded (a noisy env moves it on a zero action)
        positions.append(torch.where(done[:, None], positions[-1], td["position"]))
        done |= hit
        bar.update(e)
        if done.all():
            bar.update(e * (steps - t - 1))
            positions.extend([positions[-1]] * (steps - t - 1))
            break
    return {
        "success": done,
        "steps": first,
        "final": torch.linalg.vector_norm(positions[-1] - goal, dim=-1),
        "positions": torch.stack(positions, 1),
        "plan_seconds": plan_seconds,
        "calls": calls,
    }


@torch.no_grad()
def evaluate(
    task: EvaluationTask,
    encode: Callable[..., torch.Tensor],
    planner: MPPIPlanner,
    episodes: int = 200,
    seed: int = 1_000_003,
    replan_every: int = 1,
    episode_length: int | None = None,
    chunk: int = 50,
    progress: bool = True,
    device: torch.device | str = "cpu",
) -> MPCResult:
    """Run MPC on ``episodes`` of ``task``'s evaluation problems, ``chunk`` of them at a time.

    An episode that has reached its goal stays where it is and is no longer encoded or planned
    for: each replanning step plans the episodes still running only (their MPPI noise depends on
    which others still run, so trajectories differ from a loop that plans for every episode, in
    distribution they do not).

    Args:
        task: a :class:`~torchrl_jepa.tasks.Task` (problems, batched env, time limit).
        encode: ``pixels uint8 [E, C, 64, 64] (, velocity [E, 2]) -> z [E, D]`` (the trained
            encoder in eval mode; the velocity only for tasks with proprioception).
        planner: an :class:`MPPIPlanner` over the model's :class:`LatentGoalEnv`.
        episodes: number of problems (the paper's: 200 Wall, 80 Maze).
        seed: seed of the evaluation problems (keep it apart from the dataset seeds) and of a
            stochastic env's own randomness (``seed + i`` for the chunk from episode ``i``).
        replan_every: actions executed per plan (the paper's: 1 Wall, 4 Maze).
        episode_length: time limit (None: the task's, WS 200, WB 64, Maze 200).
        chunk: episodes simulated and planned together.
        device: where the task's simulator runs (Wall: torch, any device; Maze: the CPU).
            Encoding and planning run where ``encode`` and ``planner`` live; the results are
            returned on the CPU.
    """
    for name, value in (("episodes", episodes), ("replan_every", replan_every), ("chunk", chunk)):
        if value < 1:
            raise ValueError(f"{name} must be >= 1, got {value}")
    steps = episode_length or task.episode_length
    problems = task.evaluation_problems(episodes, seed)
    out = {k: [] for k in ("success", "steps", "final", "positions")}
    solvable: list[torch.Tensor | None] = []
    plan_seconds, calls = 0.0, 0
    bar = tqdm(total=episodes * steps, desc=f"MPC {task.label}", unit="step", disable=not progress)
    for s in range(0, episodes, chunk):
        part_problems = problems[s : s + chunk]
        env = task.make_env(part_problems, steps, device=device, seed=seed + s)
        td = task.reset(env, part_problems)
        goal = part_problems.goal.to(td["position"].device)
        part = _run_episodes(task, env, td, goal, encode, planner, steps, replan_every, bar)
        flag = getattr(env, "solvable", None)
        solvable.append(None if flag is None else flag.cpu())
        env.close()
        for key in out:
            out[key].append(part.pop(key).cpu())
        plan_seconds += part["plan_seconds"]
        calls += part["calls"]
    bar.close()
    return MPCResult(
        success=torch.cat(out["success"]),
        steps_to_success=torch.cat(out["steps"]),
        final_distance=torch.cat(out["final"]),
        positions=torch.cat(out["positions"]),
        layouts=problems.layouts,
        goals=problems.goal,
        plan_seconds=plan_seconds,
        planner_calls=calls,
        episode_steps=steps,
        solvable=None if any(f is None for f in solvable) else torch.cat(solvable),
    )
