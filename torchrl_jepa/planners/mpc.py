"""Closed-loop MPC evaluation of a world model on the real (batched) Wall and Maze environments.

Each replanning step encodes the current observations of E episodes at once (with the velocity
for the Maze; goals with zero velocity), plans with
:meth:`MPPIPlanner.plan` (horizon ``min(H, steps left)``, warm-started from the previous plan
shifted by the executed steps), executes the first ``replan_every`` actions, and repeats until
success or the time limit.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import torch
from tqdm.auto import tqdm

from torchrl_jepa.envs import maze, wall
from torchrl_jepa.envs.wall_env import WallBatchEnv, sample_tasks
from torchrl_jepa.metrics import wilson_interval
from torchrl_jepa.planners.mppi import MPPIPlanner


@dataclass
class MPCResult:
    """Outcome of an evaluation.

    Attributes:
        success: bool [E]; steps_to_success: long [E] (-1 on failure); final_distance: float [E]
            (pixels for Wall, cells for Maze; at success or at the time limit); positions: float
            [E, T+1, 2] (frozen after success); layouts: long [E, 2] (Wall ``(wall_x, door_y)``)
            or bool [E, 4, 4] (Maze open cells); goals: float [E, 2];
        plan_seconds: total time spent encoding and planning; planner_calls: number of calls.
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

    def metrics(self) -> dict[str, float]:
        """Success rate with its 95 % Wilson interval, mean final distance, steps to success and
        planning seconds per (episode) step."""
        n, k = len(self.success), int(self.success.sum())
        lo, hi = wilson_interval(k, n)
        steps = self.steps_to_success[self.success].float()
        executed = torch.where(
            self.success, self.steps_to_success, torch.tensor(self.episode_steps)
        ).sum()
        return {
            "success_rate": k / n,
            "success_ci95_low": lo,
            "success_ci95_high": hi,
            "episodes": n,
            "mean_final_distance": float(self.final_distance.mean()),
            "mean_steps_to_success": float(steps.mean()) if k else None,
            "plan_seconds_per_step": self.plan_seconds / max(1, int(executed)),
            "planner_calls": self.planner_calls,
        }


def evaluation_problems(
    episodes: int, seed: int
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The fixed evaluation set: ``(layouts, start, goal)`` from ``seed`` (see :func:`sample_tasks`)."""
    return sample_tasks(episodes, torch.Generator().manual_seed(seed))


@torch.no_grad()
def random_policy_success(
    preset: str = "wb",
    episodes: int = 200,
    seed: int = 1_000_003,
    episode_length: int | None = None,
    policy_seed: int = 0,
) -> float:
    """Success rate of uniformly random actions on the same evaluation problems (the floor that a
    planner's success rate should be compared with)."""
    p = wall.get_preset(preset)
    steps = episode_length or p.episode_length
    layouts, start, goal = evaluation_problems(episodes, seed)
    env = WallBatchEnv(episodes, preset=p.name, episode_length=steps)
    td = env.reset_to(layouts, start, goal)
    gen = torch.Generator().manual_seed(policy_seed)
    done = torch.zeros(episodes, dtype=torch.bool)
    for _ in range(steps):
        angle = torch.rand(episodes, generator=gen) * 2 * torch.pi
        norm = torch.rand(episodes, generator=gen) * p.max_norm
        action = torch.stack([norm * angle.cos(), norm * angle.sin()], -1)
        action = torch.where(done[:, None], torch.zeros_like(action), action)
        td = env.step(td.set("action", action))["next"]
        done |= td["is_success"].reshape(-1)
    return float(done.float().mean())


def _encode(encode: Callable, td, key: str = "pixels") -> torch.Tensor:
    """Encode ``td[key]`` (with the velocity when the task has one; zero for goals)."""
    if "velocity" not in td.keys():
        return encode(td[key])
    velocity = td["velocity"] if key == "pixels" else torch.zeros_like(td["velocity"])
    return encode(td[key], velocity)


def _run_episodes(env, td, goal, encode, planner, steps, replan_every, bar) -> dict:
    """The closed loop over one chunk of episodes of a batched env, from its reset ``td``."""
    e = td.batch_size[0]
    z_goal = _encode(encode, td, "goal_pixels")
    done = torch.zeros(e, dtype=torch.bool)
    first = torch.full((e,), -1, dtype=torch.long)
    positions = [td["position"].clone()]
    plan, plan_seconds, calls = None, 0.0, 0
    for t in range(steps):
        if t % replan_every == 0:
            tic = time.perf_counter()
            z = _encode(encode, td)
            plan = planner.plan(
                z,
                z_goal,
                horizon=min(planner.horizon, steps - t),
                prev_plan=plan,
                shift=replan_every,
            )
            plan_seconds += time.perf_counter() - tic
            calls += 1
        action = (
            plan[:, t % replan_every] if t % replan_every < plan.shape[1] else torch.zeros(e, 2)
        )
        action = torch.where(done[:, None], torch.zeros_like(action), action)  # finished: stay
        td = env.step(td.set("action", action))["next"]
        hit = td["is_success"].reshape(-1) & ~done
        first[hit] = t + 1
        done |= hit
        positions.append(td["position"].clone())
        bar.update(e)
        if done.all():
            bar.update(e * (steps - t - 1))
            positions.extend([td["position"].clone()] * (steps - t - 1))
            break
    return {
        "success": done,
        "steps": first,
        "final": torch.linalg.vector_norm(td["position"] - goal, dim=-1),
        "positions": torch.stack(positions, 1),
        "plan_seconds": plan_seconds,
        "calls": calls,
    }


@torch.no_grad()
def evaluate_wall(
    encode: Callable[[torch.Tensor], torch.Tensor],
    planner: MPPIPlanner,
    preset: str = "wb",
    episodes: int = 200,
    seed: int = 1_000_003,
    replan_every: int = 1,
    episode_length: int | None = None,
    chunk: int = 50,
    success_threshold: float = 1.41,
    progress: bool = True,
) -> MPCResult:
    """Run MPC on ``episodes`` Wall problems, ``chunk`` of them at a time.

    Args:
        encode: ``pixels uint8 [E, 2, 64, 64] -> z [E, D]`` (the trained encoder in eval mode).
        planner: an :class:`MPPIPlanner` over the model's :class:`LatentGoalEnv`.
        preset: ``"ws"`` or ``"wb"`` (action bound, default time limit).
        episodes: number of problems (paper: 200).
        seed: seed of the evaluation problems (keep it apart from the dataset seeds).
        replan_every: actions executed per plan (k).
        episode_length: time limit (default: the preset's, 200 for WS and 64 for WB).
        chunk: episodes simulated and planned together.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if replan_every < 1:
        raise ValueError(f"replan_every must be >= 1, got {replan_every}")
    p = wall.get_preset(preset)
    steps = episode_length or p.episode_length
    layouts, start, goal = evaluation_problems(episodes, seed)

    def make_env(sl: slice):
        env = WallBatchEnv(
            len(layouts[sl]),
            preset=p.name,
            episode_length=steps,
            success_threshold=success_threshold,
        )
        return env, env.reset_to(layouts[sl], start[sl], goal[sl])

    desc = f"MPC {preset}"
    return _evaluate_chunks(
        make_env, layouts, goal, encode, planner, steps, replan_every, chunk, desc, progress
    )


def _evaluate_chunks(
    make_env, layouts, goal, encode, planner, steps, replan_every, chunk, desc, progress
) -> MPCResult:
    """Run the closed loop over ``chunk``-sized slices of the problems; ``make_env(slice)`` gives a
    batched env and its reset TensorDict for those problems."""
    episodes = len(goal)
    out = {k: [] for k in ("success", "steps", "final", "positions")}
    plan_seconds, calls = 0.0, 0
    bar = tqdm(total=episodes * steps, desc=desc, unit="step", disable=not progress)
    for s in range(0, episodes, chunk):
        sl = slice(s, s + chunk)
        env, td = make_env(sl)
        part = _run_episodes(env, td, goal[sl], encode, planner, steps, replan_every, bar)
        env.close()
        for key in out:
            out[key].append(part.pop(key))
        plan_seconds += part["plan_seconds"]
        calls += part["calls"]
    bar.close()
    return MPCResult(
        success=torch.cat(out["success"]),
        steps_to_success=torch.cat(out["steps"]),
        final_distance=torch.cat(out["final"]),
        positions=torch.cat(out["positions"]),
        layouts=layouts,
        goals=goal,
        plan_seconds=plan_seconds,
        planner_calls=calls,
        episode_steps=steps,
    )


# ------------------------------------------------------------------------------------ Maze
def maze_evaluation_problems(
    episodes: int, seed: int, num_layouts: int = 40
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The fixed Maze evaluation set: ``(cells bool [E, 4, 4], start [E, 2], goal [E, 2])``.

    Episode ``i`` uses evaluation layout ``i mod num_layouts`` (:func:`maze.eval_layouts`, never a
    training layout) and a start/goal pair from ``default_rng([seed, i])`` (>= 3 cells apart).
    """
    import numpy as np

    layouts = maze.eval_layouts(num_layouts)
    cells, start, goal = [], [], []
    for i in range(episodes):
        c = layouts[i % num_layouts]
        s, g = maze.sample_start_goal(c, np.random.default_rng([seed, i]))
        cells.append(torch.from_numpy(c))
        start.append(torch.from_numpy(s).float())
        goal.append(torch.from_numpy(g).float())
    return torch.stack(cells), torch.stack(start), torch.stack(goal)


@torch.no_grad()
def evaluate_maze(
    encode: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    planner: MPPIPlanner,
    episodes: int = 80,
    seed: int = 1_000_003,
    replan_every: int = 4,
    episode_length: int = 200,
    chunk: int = 40,
    num_layouts: int = 40,
    progress: bool = True,
) -> MPCResult:
    """Run MPC on ``episodes`` Maze problems on unseen layouts, ``chunk`` at a time.

    Args:
        encode: ``(pixels uint8 [E, 3, 64, 64], velocity [E, 2]) -> z [E, D]``.
        planner: an :class:`MPPIPlanner` over the model's :class:`LatentGoalEnv`.
        episodes: number of problems (paper: 80).
        seed: seed of the evaluation problems.
        replan_every: actions executed per plan (paper: 4).
        episode_length: time limit in agent steps (paper: 200).
        chunk: episodes simulated and planned together (one MuJoCo env each).
        num_layouts: number of distinct evaluation layouts.
    """
    from torchrl_jepa.envs.maze_env import MazeBatchEnv

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if replan_every < 1:
        raise ValueError(f"replan_every must be >= 1, got {replan_every}")
    cells, start, goal = maze_evaluation_problems(episodes, seed, num_layouts)

    def make_env(sl: slice):
        env = MazeBatchEnv(list(cells[sl].numpy()), episode_length=episode_length)
        return env, env.reset_to(start[sl], goal[sl])

    return _evaluate_chunks(
        make_env,
        cells,
        goal,
        encode,
        planner,
        episode_length,
        replan_every,
        chunk,
        "MPC maze",
        progress,
    )


def random_policy_success_maze(
    episodes: int = 80,
    seed: int = 1_000_003,
    episode_length: int = 200,
    num_layouts: int = 40,
    policy_seed: int = 0,
) -> float:
    """Success rate of random target velocities (norm ~ U[0, 5)) on the Maze evaluation set."""
    import numpy as np

    from torchrl_jepa.envs.maze_env import MAX_SPEED, MazeEnv

    cells, start, goal = maze_evaluation_problems(episodes, seed, num_layouts)
    rng = np.random.default_rng(policy_seed)
    envs: dict[bytes, MazeEnv] = {}
    successes = 0
    for i in range(episodes):
        c = cells[i].numpy()
        if c.tobytes() not in envs:
            envs[c.tobytes()] = MazeEnv(c, episode_length)
        env = envs[c.tobytes()]
        env.set_state(start[i].numpy())
        g = goal[i].numpy()
        for _ in range(episode_length):  # physics only: the policy needs no frames
            angle, norm = rng.uniform(0, 2 * np.pi), rng.uniform(0, MAX_SPEED)
            env.move(norm * np.array([np.cos(angle), np.sin(angle)]))
            if np.linalg.norm(env.position - g) < env.success_threshold:
                successes += 1
                break
    for env in envs.values():
        env.close()
    return successes / episodes
