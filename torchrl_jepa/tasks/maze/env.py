"""PointMaze goal-reaching on gymnasium-robotics + MuJoCo, with target-velocity actions.

:class:`MazeEnv` (``gymnasium.make("torchrl_jepa/PointMaze-v0", layout=...)``) builds
gymnasium-robotics' ``PointMazeEnv`` for one layout of :mod:`torchrl_jepa.tasks.maze.layouts` and changes
three things, as the paper's Maze task needs:

* **Actions are target velocities** (norm ≤ ``max_speed`` = 5). Each step applies the constant
  actuator command that takes the ball's velocity to the target at the end of ``substeps``
  MuJoCo steps (solved from the ball's linear free-space dynamics, identified from the model at
  construction). PointMaze's actuators (gear 100, ctrl ±1: 100 N on the 4.19 kg ball, 24 m/s²)
  cannot change the velocity by up to 10 m/s in 0.04 s, so their ctrl range is raised to
  ``±ctrl_limit`` (20, i.e. 2000 N). Velocity is part of the state (inertia within a step).
* **Top-down frames**: an orthographic camera straight down over the whole 6×6 map, 3×64×64
  uint8 (``pixel = (x + 3) / 6 * 64 - 0.5``, rows from ``+y``); the red goal marker is hidden.
* **Tasks**: start and goal in open cells at least 3 cells apart on the cell graph, uniform in
  their cells; success within ``success_threshold`` (0.5, cell units as PLDM) of the goal,
  ``episode_length`` (200) steps.

Rendering uses MuJoCo's EGL backend headless (``MUJOCO_GL=egl``); this module sets
``LP_NUM_THREADS=0`` unless already set (single-threaded llvmpipe renders 64×64 frames faster).
"""

from __future__ import annotations

import gc
import importlib.util
import math
import os
import weakref

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("LP_NUM_THREADS", "0")

import gymnasium as gym  # noqa: E402

try:
    import mujoco  # noqa: E402
except ImportError as err:
    raise ImportError(
        "MazeEnv needs the maze extra (mujoco is missing): pip install torchrl-jepa[maze]"
    ) from err
if importlib.util.find_spec("gymnasium_robotics") is None:  # imported by MazeEnv (PointMazeEnv)
    raise ImportError(
        "MazeEnv needs the maze extra (gymnasium-robotics is missing):"
        " pip install torchrl-jepa[maze]"
    )
import numpy as np  # noqa: E402
import torch  # noqa: E402
from tensordict import TensorDict, TensorDictBase  # noqa: E402
from torchrl.data import Binary, Bounded, Composite, Unbounded  # noqa: E402
from torchrl.envs import EnvBase  # noqa: E402

from torchrl_jepa.envs.info import goal_info_reader  # noqa: E402
from torchrl_jepa.tasks.maze import layouts as maze  # noqa: E402

__all__ = ["MazeBatchEnv", "MazeEnv", "maze_info_reader", "orthographic_fovy", "to_pixel"]

IMAGE_SIZE = 64
CAMERA_DISTANCE = 10.0  # metres above the map (any distance: the view is orthographic)
MAX_SPEED = maze.MAX_SPEED
EPISODE_LENGTH = maze.EPISODE_LENGTH

#: Reads ``position``, ``goal_position`` and ``is_success`` from the info dict (as for Wall).
maze_info_reader = goal_info_reader


def to_pixel(xy) -> np.ndarray:
    """World ``(x, y) [..., 2]`` -> continuous pixel ``(col, row) [..., 2]`` of a 64×64 frame."""
    xy = np.asarray(xy, dtype=float)
    scale = IMAGE_SIZE / maze.MAP_SIZE
    return np.stack(
        [(xy[..., 0] + maze.HALF) * scale - 0.5, (maze.HALF - xy[..., 1]) * scale - 0.5], -1
    )


def orthographic_fovy(height: float, distance: float, version: str = mujoco.__version__) -> float:
    """The ``vis.global.fovy`` at which an orthographic free camera ``distance`` away shows a view
    ``height`` metres tall. Up to MuJoCo 4.0 an orthographic ``fovy`` *is* the height in metres;
    from 4.1 it is an angle in degrees, as for a perspective camera (4.1.0 changelog)."""
    major, minor = (int(part) for part in version.split(".")[:2])
    if (major, minor) < (4, 1):
        return float(height)
    return math.degrees(2.0 * math.atan(height / (2.0 * distance)))


def _release_gl(viewer) -> None:
    """Free a viewer's MuJoCo render context with its own GL context current, then the GL
    context. (Left to the garbage collector, the render context is freed later, in whatever
    context is then current: another env's, whose buffers it deletes; its frames turn black.)"""
    try:
        viewer.make_context_current()
        viewer.con.free()
    finally:
        viewer.opengl_context.free()


def _remove_model_file(path: str) -> None:
    """Delete the MJCF file gymnasium-robotics writes into the temp dir for every maze env.

    ``Maze.make_maze`` saves the maze's model as ``<tmpdir>/ant_maze<time>.xml`` and never removes
    it (one file per env: thousands over a Table-2 run); MuJoCo has read it by now.
    """
    try:
        os.remove(path)
    except FileNotFoundError:
        pass


def _as_layout(layout) -> np.ndarray:
    if layout is None:
        return maze.train_layouts(1)[0]
    if isinstance(layout, (int, np.integer)):
        return maze.sample_layout(np.random.default_rng(int(layout)))
    return maze.validate_layout(layout)


class MazeEnv(gym.Env):
    """PointMaze goal reaching with target-velocity actions and top-down pixels.

    Observations: ``pixels`` uint8 [3, 64, 64], ``velocity`` float32 [2] (proprioception),
    ``goal_pixels`` uint8 [3, 64, 64] (the agent at the goal, zero velocity). ``info``:
    ``position``, ``goal_position``, ``is_success``. Terminates on success, truncates at
    ``episode_length``.

    Args:
        layout: a 4×4 grid of open cells (1 = open), an int seed of
            :func:`~torchrl_jepa.tasks.maze.layouts.sample_layout`, or None (the first training layout).
        episode_length: time limit in agent steps.
        substeps: MuJoCo steps (0.01 s each) per agent step.
        max_speed: bound on the norm of the target velocity (longer actions are scaled down).
        success_threshold: success radius (cell units).
        min_cell_distance: minimum cell-graph distance between start and goal cells.
        ctrl_limit: actuator ctrl range ``[-ctrl_limit, ctrl_limit]`` (PointMaze: 1).
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the HWC frame).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 25}

    def __init__(
        self,
        layout=None,
        episode_length: int = EPISODE_LENGTH,
        substeps: int = 4,
        max_speed: float = MAX_SPEED,
        success_threshold: float = 0.5,
        min_cell_distance: int = maze.MIN_CELL_DISTANCE,
        ctrl_limit: float = 20.0,
        render_mode: str | None = None,
    ):
        from gymnasium_robotics.envs.maze.point_maze import PointMazeEnv

        for name, value in (("episode_length", episode_length), ("substeps", substeps)):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        if not max_speed > 0:
            raise ValueError(f"max_speed must be > 0, got {max_speed}")
        self.cells = _as_layout(layout)
        self.episode_length = int(episode_length)
        self.substeps = int(substeps)
        self.max_speed = float(max_speed)
        self.success_threshold = float(success_threshold)
        self.min_cell_distance = int(min_cell_distance)
        self.render_mode = render_mode

        self._maze = PointMazeEnv(
            maze_map=maze.maze_map(self.cells),
            render_mode="rgb_array",
            width=IMAGE_SIZE,
            height=IMAGE_SIZE,
            continuing_task=True,
        )
        _remove_model_file(self._maze.tmp_xml_file_path)
        self._sim = self._maze.point_env
        model = self._sim.model
        model.actuator_ctrlrange[:] = [-ctrl_limit, ctrl_limit]
        model.site_rgba[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "target"), 3] = 0.0
        model.vis.global_.orthographic = 1  # MuJoCo 3.x reads this flag, 4.x the camera's
        model.vis.global_.fovy = orthographic_fovy(maze.MAP_SIZE, CAMERA_DISTANCE)
        camera = {"elevation": -90.0, "azimuth": 90.0, "distance": CAMERA_DISTANCE}
        if hasattr(mujoco.MjvCamera(), "orthographic"):
            camera["orthographic"] = 1
        self._sim.mujoco_renderer.default_cam_config = {**camera, "lookat": np.zeros(3)}
        # The viewer (and its GL context) now, so that it is freed in the right order (below).
        self._viewer = self._sim.mujoco_renderer._get_viewer("rgb_array")
        self._release_gl = weakref.finalize(self, _release_gl, self._viewer)
        self._release_gl.atexit = False  # at exit MuJoCo terminates the display itself
        # over `substeps` free steps with a constant ctrl u: v_n = a^n v_0 + c (1 - a^n) / (1 - a) u
        a, c = self._identify_dynamics()
        n = self.substeps
        self._decay_n = a**n
        self._gain_n = c * (n * np.ones_like(a) if np.allclose(a, 1) else (1 - a**n) / (1 - a))
        self._maze.reset(seed=0)  # initialises gymnasium-robotics' goal state; we set our own

        pix = gym.spaces.Box(0, 255, (3, IMAGE_SIZE, IMAGE_SIZE), np.uint8)
        self.observation_space = gym.spaces.Dict(
            pixels=pix,
            velocity=gym.spaces.Box(-np.inf, np.inf, (2,), np.float32),
            goal_pixels=pix,
        )
        self.action_space = gym.spaces.Box(-self.max_speed, self.max_speed, (2,), np.float32)
        self._goal: np.ndarray | None = None
        self._goal_pixels: np.ndarray | None = None
        self._t = 0

    # ------------------------------------------------------------------ dynamics
    def _identify_dynamics(self) -> tuple[np.ndarray, np.ndarray]:
        """Per-axis ``v' = decay * v + gain * ctrl`` of one free-space MuJoCo step."""
        model = self._sim.model
        data = mujoco.MjData(model)
        data.qpos[:] = maze.cell_center(np.argwhere(self.cells)[0])
        data.qvel[:] = 1.0
        mujoco.mj_step(model, data)
        decay = data.qvel.copy()
        mujoco.mj_resetData(model, data)
        data.qpos[:] = maze.cell_center(np.argwhere(self.cells)[0])
        data.ctrl[:] = 1.0
        mujoco.mj_step(model, data)
        return decay, data.qvel.copy()

    def free_space_step(self) -> tuple[float, float]:
        """``(alpha, beta)`` of one free-space step: ``x' = x + alpha v + beta a`` and ``v' = a``
        for a target velocity ``a`` within reach (the positions integrate the ``substeps``
        intermediate velocities of the constant-command control)."""
        decay, gain = (float(x[0]) for x in self._identify_dynamics())
        dt, n = float(self._sim.model.opt.timestep), self.substeps
        ks = np.arange(1, n + 1)
        geometric = ks.astype(float) if np.isclose(decay, 1) else (1 - decay**ks) / (1 - decay)
        # v_k = decay^k v + gain geometric_k u, with u = (a - decay^n v) / (gain geometric_n)
        beta = dt * float(geometric.sum()) / float(geometric[-1])
        alpha = dt * float((decay**ks).sum()) - beta * decay**n
        return alpha, beta

    def control(self, velocity: np.ndarray, target: np.ndarray) -> np.ndarray:
        """The constant ctrl that takes ``velocity`` to ``target`` in ``substeps`` free steps."""
        ctrl = (target - self._decay_n * velocity) / self._gain_n
        low, high = self._sim.model.actuator_ctrlrange.T
        return np.clip(ctrl, low, high)

    # ------------------------------------------------------------------ gym API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """New episode. ``options``: ``start``/``goal`` positions [2] and initial ``velocity``
        [2] (default 0); missing start/goal are sampled with the cell-distance rule."""
        super().reset(seed=seed)
        options = options or {}
        start, goal = maze.sample_start_goal(self.cells, self.np_random, self.min_cell_distance)
        start = self._checked_position(options.get("start", start), "start")
        self._goal = self._checked_position(options.get("goal", goal), "goal")
        velocity = np.asarray(options.get("velocity", np.zeros(2)), dtype=float)
        self.set_state(start, velocity)
        self._goal_pixels = self.frame_at(self._goal)
        self._t = 0
        return self._obs(), self._info()

    def step(self, action):
        if self._goal is None:
            raise RuntimeError("call reset() before step()")
        self.move(action)
        self._t += 1
        success = self._success()
        truncated = self._t >= self.episode_length and not success
        return self._obs(), float(success), success, truncated, self._info(success)

    def move(self, action) -> None:
        """Physics of one step: drive the ball towards the target velocity ``action`` [2]."""
        target = np.asarray(action, dtype=float)
        if target.shape != (2,):
            raise ValueError(f"action must have shape [2], got {list(target.shape)}")
        if not np.isfinite(target).all():
            raise ValueError(f"action must be finite, got {target.tolist()}")
        norm = float(np.linalg.norm(target))
        if norm > self.max_speed:
            target = target * (self.max_speed / norm)
        self._sim.do_simulation(self.control(self.velocity, target), self.substeps)

    def frame(self) -> np.ndarray:
        """The top-down frame of the current state, uint8 [3, 64, 64]."""
        # Several envs share one thread, each with its GL context: this env's context is made
        # current before each frame, and no garbage collection (which may free another env's
        # context, leaving none current) runs between that and the read-back.
        gc_was_enabled = gc.isenabled()
        gc.disable()
        try:
            self._viewer.make_context_current()
            frame = self._sim.render()
        finally:
            if gc_was_enabled:
                gc.enable()
        return np.ascontiguousarray(frame.transpose(2, 0, 1))

    def render(self):
        return self.frame().transpose(1, 2, 0)

    def close(self):
        self._release_gl()
        self._maze.close()

    # ------------------------------------------------------------------ state
    @property
    def position(self) -> np.ndarray:
        return self._sim.data.qpos[:2].copy()

    @property
    def velocity(self) -> np.ndarray:
        return self._sim.data.qvel[:2].copy()

    def set_state(self, position, velocity=(0.0, 0.0)) -> None:
        """Teleport the ball (the position must be free)."""
        position = self._checked_position(position, "position")
        self._sim.set_state(position, np.asarray(velocity, dtype=float).reshape(2))

    def _checked_position(self, xy, name: str) -> np.ndarray:
        xy = np.asarray(xy, dtype=float).reshape(-1)
        if xy.shape != (2,) or not np.isfinite(xy).all():
            raise ValueError(f"{name} must be a finite position [2], got {xy.tolist()}")
        if not maze.is_free(xy, self.cells, maze.AGENT_RADIUS):
            raise ValueError(f"{name} {xy.tolist()} is not free space of this maze")
        return xy

    def frame_at(self, position, velocity=(0.0, 0.0)) -> np.ndarray:
        """The frame uint8 [3, 64, 64] of the ball at ``position [2]`` (anywhere on the map);
        the current state is restored."""
        qpos, qvel = self._sim.data.qpos.copy(), self._sim.data.qvel.copy()
        self._sim.set_state(np.asarray(position, dtype=float), np.asarray(velocity, dtype=float))
        frame = self.frame()
        self._sim.set_state(qpos, qvel)
        return frame

    def _success(self) -> bool:
        return bool(np.linalg.norm(self.position - self._goal) < self.success_threshold)

    def _obs(self) -> dict:
        return {
            "pixels": self.frame(),
            "velocity": self.velocity.astype(np.float32),
            "goal_pixels": self._goal_pixels.copy(),
        }

    def _info(self, success: bool | None = None) -> dict:
        return {
            "position": self.position.astype(np.float32),
            "goal_position": self._goal.astype(np.float32),
            "is_success": np.bool_(self._success() if success is None else success),
        }


class MazeBatchEnv(EnvBase):
    """B PointMaze episodes at once (one :class:`MazeEnv` per episode, each with its layout), as a
    TorchRL env with ``batch_size=[B]``; for vectorised MPC evaluation.

    Observation keys: ``pixels``, ``goal_pixels`` uint8 [B, 3, 64, 64], ``velocity``,
    ``position``, ``goal_position`` float [B, 2], ``is_success`` bool [B, 1]. Reward 1 on
    success; finished episodes keep their last state until reset.

    Args:
        layouts: B layouts (4×4 open-cell grids).
        episode_length, substeps, success_threshold: as :class:`MazeEnv`.
        seed: seed of the problems drawn by ``reset()``.
    """

    def __init__(
        self,
        layouts,
        episode_length: int = EPISODE_LENGTH,
        substeps: int = 4,
        success_threshold: float = 0.5,
        seed: int | None = None,
    ):
        layouts = [maze.validate_layout(c) for c in layouts]
        if not layouts:
            raise ValueError("MazeBatchEnv needs at least one layout")
        super().__init__(batch_size=torch.Size([len(layouts)]))
        self.envs = [
            MazeEnv(c, episode_length, substeps, success_threshold=success_threshold)
            for c in layouts
        ]
        self.episode_length = int(episode_length)
        b = (len(layouts),)
        image = Bounded(0, 255, b + (3, IMAGE_SIZE, IMAGE_SIZE), dtype=torch.uint8)
        self.observation_spec = Composite(
            pixels=image,
            goal_pixels=image.clone(),
            velocity=Unbounded(b + (2,)),
            position=Unbounded(b + (2,)),
            goal_position=Unbounded(b + (2,)),
            is_success=Binary(shape=b + (1,), dtype=torch.bool),
            shape=b,
        )
        self.action_spec = Bounded(-MAX_SPEED, MAX_SPEED, b + (2,))
        self.reward_spec = Unbounded(b + (1,))
        flag = Binary(shape=b + (1,), dtype=torch.bool)
        self.full_done_spec = Composite(
            done=flag, terminated=flag.clone(), truncated=flag.clone(), shape=b
        )
        self._rng = np.random.default_rng(seed)
        self._obs: list[dict] = [{} for _ in self.envs]
        self._done = torch.zeros(b, dtype=torch.bool)
        self._success = torch.zeros(b, dtype=torch.bool)

    def _set_seed(self, seed: int | None) -> None:
        self._rng = np.random.default_rng(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        mask = None if tensordict is None else tensordict.get("_reset", None)
        mask = torch.ones(self.batch_size, dtype=torch.bool) if mask is None else mask.reshape(-1)
        for i in mask.nonzero().squeeze(-1).tolist():
            seed = int(self._rng.integers(2**62))
            self._obs[i] = self._pack(*self.envs[i].reset(seed=seed))
        self._done[mask] = False
        self._success[mask] = False
        return self._observation()

    def reset_to(self, start: torch.Tensor, goal: torch.Tensor) -> TensorDictBase:
        """Start all B episodes from given free positions ``start``, ``goal`` float [B, 2]."""
        n = self.batch_size[0]
        for name, x in (("start", start), ("goal", goal)):
            if tuple(x.shape) != (n, 2):
                raise ValueError(f"{name} must have shape [{n}, 2], got {list(x.shape)}")
        for i, env in enumerate(self.envs):
            options = {"start": start[i].numpy(), "goal": goal[i].numpy()}
            self._obs[i] = self._pack(*env.reset(options=options))
        self._done.zero_()
        self._success.zero_()
        return self._observation()

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action").detach().cpu().double().numpy()
        for i, env in enumerate(self.envs):
            if self._done[i]:
                continue
            obs, _, terminated, truncated, info = env.step(action[i])
            self._obs[i] = self._pack(obs, info)
            self._success[i] = terminated
            self._done[i] = terminated or truncated
        out = self._observation()
        out.set("reward", self._success.float()[:, None])
        return out

    @staticmethod
    def _pack(obs: dict, info: dict) -> dict:
        return {**obs, **info}

    def _observation(self) -> TensorDict:
        stack = {
            k: torch.from_numpy(np.stack([o[k] for o in self._obs]))
            for k in ("pixels", "goal_pixels", "velocity", "position", "goal_position")
        }
        truncated = self._done & ~self._success
        return TensorDict(
            {
                **stack,
                "is_success": self._success[:, None].clone(),
                "done": self._done[:, None].clone(),
                "terminated": self._success[:, None].clone(),
                "truncated": truncated[:, None],
            },
            batch_size=self.batch_size,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self.envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)
