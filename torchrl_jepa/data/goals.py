"""Goal relabelling for L_VF: a goal frame from each state's own trajectory (HILP's mix).

With a layout per trajectory, a goal drawn from the batch is almost always a frame of another
layout, unreachable from the state; L_VF then mostly learns "other layout = far". Relabelling
with goals from the state's own trajectory gives reachable goals at every distance:

* with probability ``p_trajgoal``: the frame ``k`` steps later, ``k ~ Geometric(1 - gamma)``
  (``k >= 1``, mean ``1 / (1 - gamma)``), clipped to the trajectory's last frame;
* with probability ``p_futuregoal``: a frame uniform over the later frames of the trajectory
  (the last frame for the last state);
* otherwise (``p_randomgoal = 1 - p_trajgoal - p_futuregoal``): a frame uniform over the dataset
  or, with a ``layout_key``, uniform over the trajectories of the state's own layout (itself
  included): reachable goals beyond its own trajectory, e.g. across the wall, where a dataset of
  many layouts holds several trajectories of one. With a single layout (PLDM's fixed Wall) both
  are the same draw.

:class:`TrajectoryGoals` is a TorchRL :class:`~torchrl.envs.Transform` appended to the window
replay buffer (:meth:`~torchrl_jepa.data.OfflineDataset.replay_buffer`); it adds a ``goal``
sub-TensorDict ``[B, T+1]`` (one goal per frame: ``pixels``, the proprioception if any,
``episode``, ``step``) that :class:`~torchrl_jepa.objectives.ValueDistanceLoss` reads.
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.envs import Transform

from torchrl_jepa.data.storage import gather

__all__ = ["TrajectoryGoals"]


class TrajectoryGoals(Transform):
    """Add ``goal`` frames ``[B, T+1]`` to sampled ``[B, T+1]`` windows (see the module doc).

    Args:
        data: the dataset's flat frames ``[num_trajectories * F]``, trajectory-major
            (``episode = i // F``, ``step = i % F``, as :func:`~torchrl_jepa.data.save_dataset`
            stores them).
        frames_per_trajectory: F.
        gamma: discount of the geometric offsets (parameter ``1 - gamma``).
        p_trajgoal, p_futuregoal: the fractions of geometric and uniform-future goals;
            the rest are random dataset frames.
        keys: frame keys copied into ``goal`` (``episode`` and ``step`` always are).
        generator: the sampling generator (pass the replay buffer's, so one checkpointed state
            reproduces windows and goals).
        out_key: the sub-TensorDict the goals go to.
        layout_key: a frame key constant along each trajectory that names its layout (Wall:
            ``"layout"``, Maze: ``"layout_id"``): random goals are then drawn from the state's
            layout (None: from the whole dataset).
    """

    def __init__(
        self,
        data: TensorDictBase,
        frames_per_trajectory: int,
        gamma: float,
        p_trajgoal: float = 0.625,
        p_futuregoal: float = 0.0,
        keys: tuple[str, ...] = ("pixels",),
        generator: torch.Generator | None = None,
        out_key: str = "goal",
        layout_key: str | None = None,
    ) -> None:
        super().__init__()
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"gamma must lie in (0, 1), got {gamma}")
        for name, p in (("p_trajgoal", p_trajgoal), ("p_futuregoal", p_futuregoal)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {p}")
        if p_trajgoal + p_futuregoal > 1.0 + 1e-9:
            raise ValueError(
                f"p_trajgoal + p_futuregoal must be <= 1 (the rest are random goals), got "
                f"{p_trajgoal} + {p_futuregoal}"
            )
        n = data.batch_size[0]
        f = int(frames_per_trajectory)
        if f < 1 or n % f:
            raise ValueError(f"{n} frames are not whole trajectories of {f} frames")
        index = torch.arange(n)
        if not (
            torch.equal(data["episode"].reshape(-1), index // f)
            and torch.equal(data["step"].reshape(-1), index % f)
        ):
            raise ValueError(
                "the frames must be stored trajectory-major (episode i // F, step i % F)"
            )
        missing = [k for k in keys if k not in data.keys()]
        if missing:
            raise KeyError(f"goal keys {missing} are not in the data (keys: {list(data.keys())})")
        self.data, self.frames_per_trajectory = data, f
        self.gamma, self.p_trajgoal, self.p_futuregoal = float(gamma), p_trajgoal, p_futuregoal
        self.keys, self.generator, self.out_key = tuple(keys), generator, out_key
        self.layout_key = layout_key
        if layout_key is not None:
            if layout_key not in data.keys():
                raise KeyError(
                    f"layout_key {layout_key!r} is not in the data (keys: {list(data.keys())})"
                )
            per_frame = data[layout_key].reshape(n // f, f, -1)
            if not torch.equal(per_frame, per_frame[:, :1].expand_as(per_frame)):
                raise ValueError(
                    f"{layout_key!r} must be constant along each trajectory to name its layout"
                )

    @property
    def p_randomgoal(self) -> float:
        return max(0.0, 1.0 - self.p_trajgoal - self.p_futuregoal)

    def goal_indices(self, episode: torch.Tensor, step: torch.Tensor) -> torch.Tensor:
        """Flat dataset indices ``long [...]`` of the goals of the frames ``(episode, step)``."""
        g, f = self.generator, self.frames_per_trajectory
        shape = step.shape
        u = torch.rand(shape, generator=g)
        # Geometric(p) on {1, 2, ...} by inversion: ceil(log(1 - U) / log(1 - p)), 1 - p = gamma
        v = torch.rand(shape, generator=g, dtype=torch.float64)
        geometric = torch.ceil(
            torch.log1p(-v) / torch.log(torch.tensor(self.gamma, dtype=torch.float64))
        )
        geometric = (step + geometric.clamp_min(1).long()).clamp_max(f - 1)
        later = f - 1 - step  # frames after this one
        future = (
            step + torch.ceil(torch.rand(shape, generator=g, dtype=torch.float64) * later).long()
        )
        future = torch.where(later > 0, torch.maximum(future, step + 1).clamp_max(f - 1), step)
        if self.layout_key is None:
            random = torch.randint(self.data.batch_size[0], shape, generator=g)
        else:
            random = self._same_layout_frames(episode, g)
        goal_step = torch.where(u < self.p_trajgoal, geometric, future)
        same_traj = episode * f + goal_step
        return torch.where(u < self.p_trajgoal + self.p_futuregoal, same_traj, random)

    def _layout_groups(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(group [num_trajectories], members, first, size)``: each trajectory's layout group,
        the trajectories sorted by group, where each group starts in ``members``, and its size.
        Read from each trajectory's first frame at each call (a
        :class:`~torchrl_jepa.data.TrajectoryStream` replaces trajectories in place)."""
        f = self.frames_per_trajectory
        first = self.data[self.layout_key].reshape(self.data.batch_size[0] // f, f, -1)[:, 0]
        _, group = torch.unique(first, dim=0, return_inverse=True)
        counts = torch.bincount(group)
        return group, torch.argsort(group, stable=True), torch.cumsum(counts, 0) - counts, counts

    def _same_layout_frames(self, episode: torch.Tensor, g: torch.Generator | None) -> torch.Tensor:
        """A frame uniform over the trajectories of each ``episode``'s layout ``long [...]``."""
        group, members, first, size = self._layout_groups()
        own = group[episode]
        pick = (torch.rand(episode.shape, generator=g, dtype=torch.float64) * size[own]).long()
        trajectory = members[first[own] + pick.clamp_max(size[own] - 1)]
        f = self.frames_per_trajectory
        return trajectory * f + torch.randint(f, episode.shape, generator=g)

    def _call(self, tensordict: TensorDictBase) -> TensorDictBase:
        episode = tensordict["episode"].reshape(tensordict.shape)
        step = tensordict["step"].reshape(tensordict.shape)
        idx = self.goal_indices(episode, step)
        goal = gather(self.data.select(*self.keys, "episode", "step"), idx)
        tensordict.set(self.out_key, goal)
        return tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict)

    def _reset(self, tensordict, tensordict_reset):
        return tensordict_reset
