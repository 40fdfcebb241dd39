"""A point mass on an open square: the smallest goal-reaching task that is not a Wall variant.

The agent is a disk (radius 2.5 px) in a 64 x 64 frame, free in ``[LO, HI]^2`` with no obstacle;
an action moves it by at most :data:`MAX_NORM` px (clamped at the border). The shortest path is
the straight line, so the true distance, the optimal value and the ladder's oracles are
analytic. Everything the library asks of a task is here: simulator, batched env, data
collection, the :class:`Task`, its value quality, its planning oracles and its plot.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDict, TensorDictBase
from torch import nn
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_jepa.data.format import trajectory_fields
from torchrl_jepa.envs.latent import project_actions
from torchrl_jepa.metrics import pearson, spearman
from torchrl_jepa.planners.config import MPPIConfig, register_preset
from torchrl_jepa.tasks import Oracles, Problems, Task
from torchrl_jepa.tasks.oracles import discounted_cost

NAME = "open_square"
SIZE, LO, HI, RADIUS = 64, 4.0, 59.0, 2.5
MAX_NORM = 3.0
SUCCESS_RADIUS = 2.0
START_GOAL = (20.0, 32.0)  # px between an evaluation problem's start and goal

PRESET = MPPIConfig(  # registered by register()
    name=NAME,
    num_samples=200,
    horizon=24,
    temperature=0.005,
    noise_sigma=12.0,
    action_scale=1.25,
)


# ---- simulator
def step(pos: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
    return (pos + project_actions(action.to(pos.dtype), MAX_NORM)).clamp(LO, HI)


def render(pos: torch.Tensor) -> torch.Tensor:
    """``float [N, 2] -> uint8 [N, 1, 64, 64]``: an anti-aliased disk at each position."""
    grid = torch.arange(SIZE, dtype=torch.float32, device=pos.device)
    dx = grid[None, None, :] - pos[:, 0, None, None].float()
    dy = grid[None, :, None] - pos[:, 1, None, None].float()
    cover = (RADIUS + 0.5 - (dx.square() + dy.square()).sqrt()).clamp(0, 1)
    return (cover * 255).round().to(torch.uint8)[:, None]


def read_position(pixels: torch.Tensor) -> torch.Tensor:
    """The oracle encoder: the disk's centroid, ``uint8 [N, 1, 64, 64] -> float [N, 2]``."""
    blob = pixels[:, 0].float()
    grid = torch.arange(SIZE, dtype=torch.float32, device=pixels.device)
    mass = blob.sum((1, 2)).clamp_min(1e-6)
    return torch.stack([(blob.sum(1) * grid).sum(1) / mass, (blob.sum(2) * grid).sum(1) / mass], -1)


def sample_positions(n: int, gen: torch.Generator) -> torch.Tensor:
    return LO + torch.rand(n, 2, generator=gen) * (HI - LO)


def random_actions(shape: tuple[int, ...], gen: torch.Generator) -> torch.Tensor:
    angle = torch.rand(shape, generator=gen) * 2 * torch.pi
    norm = torch.rand(shape, generator=gen) * MAX_NORM
    return torch.stack([norm * angle.cos(), norm * angle.sin()], -1)


# ---- env
class OpenSquareEnv(EnvBase):
    """B episodes at once (TorchRL, ``batch_size=[B]``), started by :meth:`reset_to`."""

    def __init__(self, num_envs: int, episode_length: int, device: torch.device | str = "cpu"):
        super().__init__(batch_size=torch.Size([num_envs]), device=device)
        b = (num_envs,)
        image = Bounded(0, 255, b + (1, SIZE, SIZE), dtype=torch.uint8)
        self.observation_spec = Composite(
            pixels=image,
            goal_pixels=image.clone(),
            position=Unbounded(b + (2,)),
            goal_position=Unbounded(b + (2,)),
            is_success=Binary(shape=b + (1,), dtype=torch.bool),
            shape=b,
        )
        self.action_spec = Bounded(-MAX_NORM, MAX_NORM, b + (2,))
        self.reward_spec = Unbounded(b + (1,))
        flag = Binary(shape=b + (1,), dtype=torch.bool)
        self.full_done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=b
        )
        self.episode_length = episode_length
        self._pos = torch.zeros(num_envs, 2, device=self.device)
        self._goal = torch.zeros(num_envs, 2, device=self.device)
        self._t = 0

    def _set_seed(self, seed: int | None) -> None:  # deterministic dynamics
        pass

    def _observation(self, success: torch.Tensor) -> TensorDict:
        return TensorDict(
            {
                "pixels": render(self._pos),
                "goal_pixels": render(self._goal),
                "position": self._pos.clone(),
                "goal_position": self._goal.clone(),
                "is_success": success[:, None],
            },
            batch_size=self.batch_size,
            device=self.device,
        )

    def reset_to(self, start: torch.Tensor, goal: torch.Tensor) -> TensorDictBase:
        self._pos, self._goal, self._t = start.to(self.device), goal.to(self.device), 0
        done = torch.zeros(self.batch_size[0], 1, dtype=torch.bool, device=self.device)
        return self._observation(done[:, 0]).update(
            {"done": done, "terminated": done.clone(), "truncated": done.clone()}
        )

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        gen = torch.Generator().manual_seed(0)
        n = self.batch_size[0]
        return self.reset_to(sample_positions(n, gen), sample_positions(n, gen))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._pos = step(self._pos, tensordict["action"])
        self._t += 1
        success = torch.linalg.vector_norm(self._pos - self._goal, dim=-1) < SUCCESS_RADIUS
        out = self._observation(success)
        truncated = torch.full_like(success, self._t >= self.episode_length) & ~success
        out["reward"] = success[:, None].float()
        out["terminated"] = success[:, None]
        out["truncated"] = truncated[:, None]
        out["done"] = (success | truncated)[:, None]
        return out


# ---- oracles (the straight line is the shortest path)
class TrueDynamics(nn.Module):
    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return step(z, action)


class StraightLineCost(nn.Module):
    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return torch.linalg.vector_norm(z - g, dim=-1)


class OptimalValueCost(StraightLineCost):
    def __init__(self, gamma: float, step_length: float):
        super().__init__()
        self.gamma, self.step_length = gamma, step_length

    def forward(self, z, g):
        return discounted_cost(super().forward(z, g), self.gamma, self.step_length)


class LearnedDistanceOnTrueStates(nn.Module):
    """The learned distance of the rendered true states, exact (no table: rendering is cheap)."""

    grid_step = 0.0

    def __init__(self, encode, distance):
        super().__init__()
        self.encode, self.distance = encode, distance

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        z, g = torch.broadcast_tensors(z, g)
        flat_z, flat_g = z.reshape(-1, 2), g.reshape(-1, 2)
        d = self.distance(self.encode(render(flat_z)), self.encode(render(flat_g)))
        return d.float().reshape(z.shape[:-1])


# ---- the task
@dataclass(frozen=True)
class OpenSquareTask(Task):
    distance_unit: ClassVar[str] = "px"
    value_quality_metric: ClassVar[str | None] = "spearman"
    eval_budgets: ClassVar[dict[str, dict[str, int]]] = {
        "paper": {"episodes": 20, "replan_every": 2}
    }

    def generate(self, num_trajectories, seed, length=None, progress=True, workers=2):
        length = self.data_length if length is None else length
        gen = torch.Generator().manual_seed(seed)
        actions = random_actions((num_trajectories, length), gen)
        positions = [sample_positions(num_trajectories, gen)]
        for t in range(length):
            positions.append(step(positions[-1], actions[:, t]))
        pos = torch.stack(positions, 1).reshape(-1, 2)
        frames = length + 1
        pad = torch.zeros(num_trajectories, 1, 2)
        data = TensorDict(
            {
                "pixels": render(pos),
                "action": torch.cat([actions, pad], 1).reshape(-1, 2),
                "position": pos,
                **trajectory_fields(num_trajectories, frames),
            },
            batch_size=[num_trajectories * frames],
        )
        norms = torch.linalg.vector_norm(actions, dim=-1)
        stats = {
            "num_trajectories": num_trajectories,
            "frames_per_trajectory": frames,
            "num_frames": num_trajectories * frames,
            "action_norm_mean": float(norms.mean()),
            "action_norm_std": float(norms.std()),
        }
        return data, self._meta(data, stats, seed, "uniform random actions", task=NAME)

    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        gen = torch.Generator().manual_seed(seed)
        start, goal = sample_positions(episodes, gen), sample_positions(episodes, gen)
        for _ in range(1000):  # redraw the goals too near or too far from their start
            d = torch.linalg.vector_norm(start - goal, dim=-1)
            redraw = (d < START_GOAL[0]) | (d > START_GOAL[1])
            if not redraw.any():
                break
            goal[redraw] = sample_positions(int(redraw.sum()), gen)
        return Problems(torch.zeros(episodes, 1, dtype=torch.long), start, goal)

    def make_env(self, problems, episode_length=None, device="cpu", seed=None):
        return OpenSquareEnv(len(problems), episode_length or self.episode_length, device)

    def reset(self, env, problems):
        return env.reset_to(problems.start, problems.goal)

    def random_policy_success(self, episodes, seed, episode_length=None, policy_seed=0):
        problems = self.evaluation_problems(episodes, seed)
        gen = torch.Generator().manual_seed(policy_seed)
        pos, done = problems.start, torch.zeros(episodes, dtype=torch.bool)
        for _ in range(episode_length or self.episode_length):
            pos = step(pos, random_actions((episodes,), gen))
            done |= torch.linalg.vector_norm(pos - problems.goal, dim=-1) < SUCCESS_RADIUS
        return float(done.float().mean())

    @torch.no_grad()
    def value_quality(self, encode, distance, num_pairs, seed, *, gamma=None):
        gen = torch.Generator().manual_seed(seed)
        s, g = sample_positions(num_pairs, gen), sample_positions(num_pairs, gen)
        learned = distance(encode(render(s)), encode(render(g))).float().cpu()
        true = torch.linalg.vector_norm(s - g, dim=-1)
        return {
            "spearman": spearman(learned, true),
            "pearson": pearson(learned, true),
            "num_pairs": num_pairs,
        }

    def planning_oracles(
        self, encode, distance, gamma, *, problems, action_norm, grid_step=None, bf16=False
    ):
        table = LearnedDistanceOnTrueStates(encode, distance)
        with torch.no_grad():
            probe = sample_positions(64, torch.Generator().manual_seed(0))
            mean = float(table(probe, problems.goal[:1].expand_as(probe)).mean())
        return Oracles(
            read_position,
            TrueDynamics(),
            2,
            StraightLineCost(),
            OptimalValueCost(gamma, action_norm),
            table,
            {"mean_abs_error": 0.0, "max_abs_error": 0.0, "mean_distance": mean, "positions": 64},
            "px",
        )

    def plot_trajectories(self, result, path, title=""):
        from matplotlib.patches import Rectangle

        from torchrl_jepa.tasks.plots import plot_episodes

        def draw(ax, layout):
            ax.add_patch(Rectangle((LO, LO), HI - LO, HI - LO, fill=False))
            ax.set_xlim(0, SIZE)
            ax.set_ylim(SIZE, 0)

        return plot_episodes(
            draw, result.positions, result.layouts, result.goals, result.success, path, 8, title
        )


def open_square_task(**options: Any) -> Task:
    task = OpenSquareTask(
        name=NAME,
        in_channels=1,
        proprio_dim=0,
        action_bound=MAX_NORM,
        episode_length=48,
        data_length=32,
        planner_preset=PRESET.name,
        vcreg_over="batch",
    )
    return task.with_options(**options)


def register() -> None:
    """The registration: the task and its planner preset, and its ``task=open_square`` option of
    the recipe's config (:func:`unregister` undoes the first two)."""
    from torchrl_jepa.experiment.resolvers import register_task_config
    from torchrl_jepa.planners.config import PRESETS
    from torchrl_jepa.tasks import TASKS, register_task

    if NAME not in PRESETS:
        register_preset(PRESET)
    if NAME not in TASKS:
        register_task(NAME, open_square_task)
    register_task_config(NAME)


def unregister() -> None:
    from torchrl_jepa.planners.config import PRESETS
    from torchrl_jepa.tasks import TASKS

    TASKS.pop(NAME, None)
    PRESETS.pop(NAME, None)
