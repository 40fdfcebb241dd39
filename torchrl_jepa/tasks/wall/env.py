"""Wall goal-reaching environments over the batched simulator of :mod:`torchrl_jepa.tasks.wall.sim`.

* :class:`WallEnv` — a gymnasium env (``gymnasium.make("torchrl_jepa/Wall-v0", preset="ws")``),
  usable through TorchRL's ``GymEnv`` / ``GymWrapper``;
* :class:`WallBatchEnv` — a TorchRL ``EnvBase`` with ``batch_size=[B]`` that runs B episodes at
  once (vectorised MPC evaluation).

Both sample tasks with :func:`sample_tasks` and step with the same ``step_positions``, so they
agree with each other and with the datasets.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_jepa.envs.info import goal_info_reader
from torchrl_jepa.tasks.wall import sim as wall

OBS_SHAPE = (2, wall.SIZE, wall.SIZE)
_DYNAMICS_STREAM = 0xD00E  # the dynamics generator's seed: SeedSequence([seed, this])


def sample_tasks(
    n: int, generator: torch.Generator | None = None, pool: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``n`` goal-reaching problems: ``(layouts long [n, 2], start float [n, 2], goal float [n, 2])``.

    Each has its own layout, uniform over ``pool`` (``long [P, 2]``; None: all layouts); start
    and goal lie in opposite rooms, at least ``wall.TASK_MARGIN`` from any wall.
    """
    layouts = wall.sample_layouts(n, generator, pool)
    start, goal = wall.sample_start_goal(layouts, generator)
    return layouts, start, goal


def to_rgb(
    pixels: np.ndarray | torch.Tensor, goal: np.ndarray | torch.Tensor | None = None
) -> np.ndarray:
    """An ``uint8 [64, 64, 3]`` picture of an observation: walls grey, agent red, goal green."""
    pixels = np.asarray(pixels)
    rgb = np.repeat(pixels[1, :, :, None] // 2, 3, axis=-1)
    rgb[..., 0] = np.maximum(rgb[..., 0], pixels[0])
    if goal is not None:
        rgb[..., 1] = np.maximum(rgb[..., 1], np.asarray(goal)[0])
    return rgb


class WallEnv(gym.Env):
    """Gymnasium Wall goal-reaching env (paper §4.1).

    Each ``reset`` draws a new layout (wall x, door y), a start and a goal on opposite sides of
    the wall. Observations are ``{"pixels", "goal_pixels"}``, both uint8 [2, 64, 64]; actions are
    displacements whose norm is clipped to the preset's bound. The episode terminates on success
    (``||position - goal|| < success_threshold``) and is truncated at ``episode_length`` steps.

    Args:
        preset: ``"ws"`` or ``"wb"`` (action bound and default episode length).
        episode_length: time limit; defaults to the preset's (200 for WS, 64 for WB).
        success_threshold: success radius in pixels.
        layout: fix the layout ``(wall_x, door_y)`` instead of sampling one per reset.
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        preset: str = "ws",
        episode_length: int | None = None,
        success_threshold: float = 1.41,
        layout: tuple[int, int] | None = None,
        render_mode: str | None = None,
    ):
        self.preset = wall.get_preset(preset)
        self.episode_length = episode_length or self.preset.episode_length
        if self.episode_length < 1:
            raise ValueError(f"episode_length must be >= 1, got {self.episode_length}")
        self.success_threshold = success_threshold
        self.fixed_layout = None if layout is None else wall.check_layouts(torch.tensor([layout]))
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        image = gym.spaces.Box(0, 255, OBS_SHAPE, dtype=np.uint8)
        self.observation_space = gym.spaces.Dict({"pixels": image, "goal_pixels": image})
        m = self.preset.max_norm
        self.action_space = gym.spaces.Box(-m, m, (2,), dtype=np.float32)
        self._layout = self._pos = self._goal = self._goal_pixels = None
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        generator = torch.Generator().manual_seed(int(self.np_random.integers(2**62)))
        layouts, start, goal = sample_tasks(1, generator)
        if self.fixed_layout is not None:
            layouts = self.fixed_layout
            start, goal = wall.sample_start_goal(layouts, generator)
        self._layout, self._pos, self._goal = layouts, start, goal
        self._goal_pixels = wall.render(goal, layouts)[0].numpy()
        self._t = 0
        return self._obs(), self._info()

    def step(self, action):
        if self._pos is None:
            raise RuntimeError("call reset() before step()")
        action = torch.as_tensor(np.asarray(action, dtype=np.float32))
        if action.shape != (2,):
            raise ValueError(f"action must have shape [2], got {list(action.shape)}")
        self._pos = wall.step_positions(self._pos, action[None], self._layout, self.preset.max_norm)
        self._t += 1
        success = bool(wall.is_success(self._pos, self._goal, self.success_threshold)[0])
        truncated = self._t >= self.episode_length and not success
        return self._obs(), float(success), success, truncated, self._info(success)

    def set_position(self, position) -> None:
        """Teleport the agent (tests, demos); the position must be free."""
        pos = torch.as_tensor(np.asarray(position, dtype=np.float32)).reshape(1, 2)
        if not wall.is_free(pos, self._layout).all():
            raise ValueError(f"position {pos[0].tolist()} is inside a wall")
        self._pos = pos

    def render(self):
        return to_rgb(self._obs()["pixels"], self._goal_pixels)

    def _obs(self) -> dict:
        return {
            "pixels": wall.render(self._pos, self._layout)[0].numpy(),
            "goal_pixels": self._goal_pixels.copy(),
        }

    def _info(self, success: bool | None = None) -> dict:
        if success is None:
            success = bool(wall.is_success(self._pos, self._goal, self.success_threshold)[0])
        return {
            "position": self._pos[0].numpy().copy(),
            "goal_position": self._goal[0].numpy().copy(),
            "layout": self._layout[0].numpy().copy(),
            "is_success": np.bool_(success),
        }


class WallBatchEnv(EnvBase):
    """B Wall goal-reaching episodes at once, as a TorchRL env with ``batch_size=[B]``.

    Observation keys: ``pixels`` and ``goal_pixels`` uint8 [B, 2, 64, 64], ``position`` and
    ``goal_position`` float [B, 2], ``layout`` long [B, 2], ``is_success`` bool [B, 1].
    Reward is 1 on success. Partial resets (``"_reset"``) draw new problems for the masked
    episodes only; problems are reproducible from :meth:`set_seed`.

    A stochastic Wall adds Gaussian noise of std ``noise`` px to every executed step and closes
    an episode's door with probability ``door_closed`` (drawn at reset; the frame shows it open);
    both come from the env's own dynamics generator, seeded with the problems' (:meth:`set_seed`),
    and neither draws anything at 0 (the deterministic env). :attr:`door_open` is the per-episode
    door, :attr:`solvable` whether the goal can be reached (None when every episode can).

    Args:
        num_envs: B.
        preset: ``"ws"`` or ``"wb"``.
        episode_length: time limit (default: the preset's).
        success_threshold: success radius in pixels.
        seed: seed of the problem generator (problems are drawn on the CPU) and, derived from
            it, of the dynamics generator.
        device: where the simulator and the renderer run (torch throughout: a GPU works).
        noise: σ (px) of the step noise. door_closed: probability that an episode's door is closed.
    """

    def __init__(
        self,
        num_envs: int,
        preset: str = "ws",
        episode_length: int | None = None,
        success_threshold: float = 1.41,
        seed: int | None = None,
        device: torch.device | str = "cpu",
        noise: float = 0.0,
        door_closed: float = 0.0,
    ):
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, got {num_envs}")
        if not noise >= 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        if not 0 <= door_closed <= 1:
            raise ValueError(f"door_closed must lie in [0, 1], got {door_closed}")
        self.noise, self.door_closed = float(noise), float(door_closed)
        super().__init__(batch_size=torch.Size([num_envs]), device=device)
        self.preset = wall.get_preset(preset)
        self.episode_length = episode_length or self.preset.episode_length
        self.success_threshold = success_threshold
        b = (num_envs,)
        image = Bounded(0, 255, b + OBS_SHAPE, dtype=torch.uint8)
        self.observation_spec = Composite(
            pixels=image,
            goal_pixels=image.clone(),
            position=Unbounded(b + (2,)),
            goal_position=Unbounded(b + (2,)),
            layout=Unbounded(b + (2,), dtype=torch.int64),
            is_success=Binary(shape=b + (1,), dtype=torch.bool),
            shape=b,
        )
        m = self.preset.max_norm
        self.action_spec = Bounded(-m, m, b + (2,))
        self.reward_spec = Unbounded(b + (1,))
        flag = Binary(shape=b + (1,), dtype=torch.bool)
        self.full_done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=b
        )
        self._generator = torch.Generator()
        self._dynamics_generator = torch.Generator()
        self._set_seed(seed)
        dev = self.device
        self._layout = torch.zeros(num_envs, 2, dtype=torch.long, device=dev)
        self._pos = torch.zeros(num_envs, 2, device=dev)
        self._goal = torch.zeros(num_envs, 2, device=dev)
        self._goal_pixels = torch.zeros((num_envs,) + OBS_SHAPE, dtype=torch.uint8, device=dev)
        self._t = torch.zeros(num_envs, dtype=torch.long, device=dev)
        self.door_open = torch.ones(num_envs, dtype=torch.bool, device=dev)
        self._solvable = torch.ones(num_envs, dtype=torch.bool, device=dev)

    def _set_seed(self, seed: int | None) -> None:
        seed = seed if seed is not None else torch.seed() % 2**62
        self._generator.manual_seed(seed)
        state = np.random.SeedSequence([seed, _DYNAMICS_STREAM]).generate_state(1, np.uint64)[0]
        self._dynamics_generator.manual_seed(int(state >> np.uint64(1)))

    @property
    def solvable(self) -> torch.Tensor | None:
        """bool [B]: the episode's goal is reachable (its door open, or start and goal in the same
        room); None where no door can close (every episode is)."""
        return self._solvable.clone() if self.door_closed > 0 else None

    def _draw_doors(self, idx: torch.Tensor) -> None:
        """The doors of episodes ``idx`` (from the dynamics generator; none drawn at p = 0)."""
        if self.door_closed > 0:
            u = torch.rand(len(idx), generator=self._dynamics_generator).to(self.device)
            self.door_open[idx] = u >= self.door_closed
        same_room = wall.side_of_wall(self._pos[idx], self._layout[idx]) == wall.side_of_wall(
            self._goal[idx], self._layout[idx]
        )
        self._solvable[idx] = self.door_open[idx] | same_room

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        idx = (
            torch.arange(self.batch_size[0], device=self.device)
            if mask is None
            else mask.reshape(-1).nonzero().squeeze(-1)
        )
        layouts, start, goal = (x.to(self.device) for x in sample_tasks(len(idx), self._generator))
        self._layout[idx], self._pos[idx], self._goal[idx] = layouts, start, goal
        self._goal_pixels[idx] = wall.render(goal, layouts)
        self._t[idx] = 0
        self._draw_doors(idx)
        return self._observation(self._no_success())

    def _no_success(self) -> torch.Tensor:
        return torch.zeros(self.batch_size[0], dtype=torch.bool, device=self.device)

    def reset_to(
        self, layouts: torch.Tensor, start: torch.Tensor, goal: torch.Tensor
    ) -> TensorDictBase:
        """Start all B episodes from given problems (e.g. a fixed evaluation set).

        Args:
            layouts: long [B, 2]; start, goal: float [B, 2], free positions.
        """
        n = self.batch_size[0]
        layouts, start, goal = (x.to(self.device, copy=True) for x in (layouts, start, goal))
        layouts = wall.check_layouts(layouts)
        for name, x in (("layouts", layouts), ("start", start), ("goal", goal)):
            if x.shape != (n, 2):
                raise ValueError(f"{name} must have shape [{n}, 2], got {list(x.shape)}")
        for name, x in (("start", start), ("goal", goal)):
            if not wall.is_free(x, layouts).all():
                raise ValueError(f"every {name} position must be free (outside the walls)")
        self._layout, self._pos, self._goal = layouts, start.float(), goal.float()
        self._goal_pixels = wall.render(self._goal, self._layout)
        self._t.zero_()
        self._draw_doors(torch.arange(n, device=self.device))
        return self._observation(self._no_success())

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").to(self.device)
        noise = door = None
        if self.noise > 0:
            shape = (self.batch_size[0], 2)
            noise = torch.randn(shape, generator=self._dynamics_generator).mul_(self.noise)
        if self.door_closed > 0:
            door = self.door_open
        self._pos = wall.step_positions(
            self._pos, action, self._layout, self.preset.max_norm, noise, door
        )
        self._t += 1
        success = wall.is_success(self._pos, self._goal, self.success_threshold)
        out = self._observation(success)
        out.set("reward", success.float()[:, None])
        return out

    def _observation(self, success: torch.Tensor) -> TensorDict:
        truncated = (self._t >= self.episode_length) & ~success
        done = success | truncated
        return TensorDict(
            {
                "pixels": wall.render(self._pos, self._layout),
                "goal_pixels": self._goal_pixels.clone(),
                "position": self._pos.clone(),
                "goal_position": self._goal.clone(),
                "layout": self._layout.clone(),
                "is_success": success[:, None],
                "done": done[:, None],
                "terminated": success[:, None],
                "truncated": truncated[:, None],
            },
            batch_size=self.batch_size,
            device=self.device,
        )


#: Reads ``position``, ``goal_position`` and ``is_success`` from the info dict:
#: ``GymEnv("torchrl_jepa/Wall-v0", preset="ws").set_info_dict_reader(wall_info_reader())``.
wall_info_reader = goal_info_reader
