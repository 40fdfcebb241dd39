"""Wall WS / WB: a 64 x 64 arena split by a wall with a door (PLDM's task, the paper's WS and WB
datasets), with its MPPI presets."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, ClassVar

import torch
from tensordict import TensorDict

from torchrl_jepa.planners.config import MPPIConfig, register_preset
from torchrl_jepa.tasks.base import DeviceLike, Problems, Rollouts, Task
from torchrl_jepa.tasks.oracles import Oracles
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.env import WallBatchEnv, sample_tasks
from torchrl_jepa.tasks.wall.quality import wall_value_quality
from torchrl_jepa.validation import FieldError, check_range

#: Paper, Wall-WS: 2000 samples, noise 12 (PLDM variance), λ 0.005, horizon 96.
WALL_WS = register_preset(
    MPPIConfig(
        name="wall_ws",
        num_samples=2000,
        horizon=96,
        temperature=0.005,
        noise_sigma=12.0,
        action_scale=0.75,
    )
)
#: Paper, Wall-WB: as WS with horizon 64; actions twice as large (scale 1.5 px).
WALL_WB = register_preset(WALL_WS.replace(name="wall_wb", horizon=64, action_scale=1.5))


#: the seed of the order in which ``train_layouts`` takes its layouts from the train pool
TRAIN_LAYOUTS_SEED = 38


@dataclass(frozen=True)
class WallTask(Task):
    """Wall WS / WB: a 64 x 64 arena split by a wall with a door (see :mod:`~torchrl_jepa.tasks.wall.sim`).

    ``layout="fixed"`` uses PLDM's single layout everywhere; ``layout="random"`` gives every
    trajectory its own layout from the train layouts and evaluates on held-out layouts;
    ``layout="validation"`` is ``random``'s model-selection split: data from part of the train
    layouts, evaluation on the rest of them (:func:`~torchrl_jepa.tasks.wall.sim.layout_pool`).

    A stochastic Wall (the paper's conclusion: IQL's expectile value is optimistic where chance
    decides): ``noise`` σ (px) of Gaussian noise on every executed step, ``door_closed`` the
    probability that the door is closed for a whole trajectory / episode (unseen: the frame shows
    it open). Both hold in the data (from the data seed) and in evaluation (from the evaluation
    seed); at 0 they draw nothing (today's task bit for bit), otherwise they name the dataset
    and the run (:attr:`label`, e.g. ``wb-fixed-noise0.5``). The ladder's oracles plan the
    expected cost over the noise (:meth:`planning_oracles`); value quality adds the expected
    value where a door may be closed (:meth:`value_quality`).

    ``train_layouts`` N > 0 (``random`` / ``validation``) draws the data from N of the train
    layouts only (PLDM's "training maps" curve: the same trajectories over fewer layouts, more of
    them per layout): the first N of a fixed seeded order of the train pool, so that a smaller N's
    layouts are among a larger one's. The evaluation layouts do not change; N names the dataset
    and the run (``wb-random-train_layouts100``).
    """

    layout: str = "fixed"
    arena: wall.WallPreset | None = (
        None  # the action statistics and episode settings (None: the name's)
    )
    noise: float = 0.0  # σ (px) of the Gaussian noise added to each executed step
    door_closed: float = 0.0  # probability that an episode's door is closed (a solid wall)
    train_layouts: int = 0  # the data's layouts: N of the train pool (0: all of them)
    identity_options: ClassVar[tuple[str, ...]] = ("noise", "door_closed", "train_layouts")
    distance_unit: ClassVar[str] = "px"
    layout_key: ClassVar[str | None] = "layout"  # [wall x, door y], fixed layout too
    layout_channel: ClassVar[int | None] = 1  # pixels[1]: the border and the wall
    layout_modes: ClassVar[tuple[str, ...]] = wall.LAYOUT_MODES
    streamable: ClassVar[bool] = True  # batched torch: data.source=stream
    #: the paper's protocol (200 problems, replanning every step); cpu: replanning every 2 steps
    eval_budgets: ClassVar[dict[str, dict[str, int]]] = {
        "paper": {"episodes": 200, "replan_every": 1},
        "cpu": {"episodes": 200, "replan_every": 2},
    }
    value_quality_metric: ClassVar[str | None] = "spearman"

    def __post_init__(self):
        super().__post_init__()
        if self.layout not in wall.LAYOUT_MODES:
            raise FieldError(
                "layout", f"layout must be one of {list(wall.LAYOUT_MODES)}, got {self.layout!r}"
            )
        check_range("noise", self.noise, 0)
        check_range("door_closed", self.door_closed, 0, 1)
        check_range("train_layouts", self.train_layouts, 0)
        if self.train_layouts:
            if self.layout == "fixed":
                raise FieldError(
                    "train_layouts",
                    "train_layouts needs layout random or validation (the fixed layout is one),"
                    f" got {self.train_layouts} with layout 'fixed'",
                )
            pool = len(wall.layout_pool(self.layout, "train"))
            check_range("train_layouts", self.train_layouts, 0, pool)

    @property
    def mode(self) -> str:
        return self.layout

    @property
    def preset(self) -> wall.WallPreset:
        return wall.get_preset(self.arena or self.name)

    def layouts(self, split: str) -> torch.Tensor:
        """``long [P, 2]``: the data (``"train"``: :attr:`train_layouts` of the pool when set)
        or evaluation (``"eval"``) layouts."""
        pool = wall.layout_pool(self.layout, split)
        if split != "train" or not self.train_layouts:
            return pool
        order = torch.randperm(
            len(pool), generator=torch.Generator().manual_seed(TRAIN_LAYOUTS_SEED)
        )
        return pool[order[: self.train_layouts].sort().values]

    def generate(self, num_trajectories, seed, length=None, progress=True, workers=2):
        from torchrl_jepa.tasks.wall.collect import generate_wall_trajectories

        data, stats = generate_wall_trajectories(
            self.preset,
            num_trajectories,
            seed,
            self.data_length if length is None else length,
            progress=progress,
            layouts=self.layouts("train"),
            noise=self.noise,
            door_closed=self.door_closed,
        )
        generator = "heading random walk, von Mises kappa=5, door-anchored crossing half"
        return data, self._meta(data, stats, seed, generator, task="wall", layout_mode=self.layout)

    def describe_dataset(self, meta):
        closed = meta.get("door_closed_count")
        return (
            f"  crossing the wall {meta['crossing_count']} ({meta['crossing_fraction']:.1%})\n"
            f"  action norm       mean {meta['action_norm_mean']:.3f}, std"
            f" {meta['action_norm_std']:.3f}, max {meta['action_max_norm']}\n"
            + (f"  step noise        sigma {meta['noise']} px\n" if "noise" in meta else "")
            + (f"  door closed       {closed} trajectories\n" if closed is not None else "")
        )

    def evaluation_problems(self, episodes: int, seed: int) -> Problems:
        """Starts and goals in opposite rooms of the evaluation layouts, from ``seed``."""
        gen = torch.Generator().manual_seed(seed)
        return Problems(*sample_tasks(episodes, gen, self.layouts("eval")))

    def make_env(
        self,
        problems: Problems,
        episode_length: int | None = None,
        device: DeviceLike = "cpu",
        seed: int | None = None,
    ) -> WallBatchEnv:
        """The batched env of ``problems``; ``seed`` seeds its step noise and doors."""
        steps = episode_length or self.episode_length
        return WallBatchEnv(
            len(problems),
            preset=self.preset,
            episode_length=steps,
            seed=seed,
            device=device,
            noise=self.noise,
            door_closed=self.door_closed,
        )

    def reset(self, env: WallBatchEnv, problems: Problems) -> TensorDict:
        return env.reset_to(problems.layouts, problems.start, problems.goal)

    @torch.no_grad()
    def random_policy_success(self, episodes, seed, episode_length=None, policy_seed=0):
        steps = episode_length or self.episode_length
        problems = self.evaluation_problems(episodes, seed)
        env = self.make_env(problems, steps, seed=seed)
        td = self.reset(env, problems)
        gen = torch.Generator().manual_seed(policy_seed)
        done = torch.zeros(episodes, dtype=torch.bool)
        for _ in range(steps):
            angle = torch.rand(episodes, generator=gen) * 2 * torch.pi
            norm = torch.rand(episodes, generator=gen) * self.action_bound
            action = torch.stack([norm * angle.cos(), norm * angle.sin()], -1)
            action = torch.where(done[:, None], torch.zeros_like(action), action)
            td = env.step(td.set("action", action))["next"]
            done |= td["is_success"].reshape(-1)
        return float(done.float().mean())

    def value_quality(self, encode, distance, num_pairs, seed, *, gamma=None):
        """:func:`~torchrl_jepa.tasks.wall.quality.wall_value_quality` on the evaluation layouts;
        where the door may be closed also against the expected value at discount ``gamma``
        (needed then), with the preset's mean action norm as the step length ℓ (the mean of
        the data's action norms: their Gaussian is clipped symmetrically about it)."""
        return wall_value_quality(
            encode,
            distance,
            num_pairs,
            seed,
            layouts=self.layouts("eval"),
            door_closed=self.door_closed,
            gamma=gamma,
            step_length=self.preset.norm_mean,
        )

    def value_quality_summary(self, quality):
        if not quality:
            return super().value_quality_summary(quality)
        line = (
            f"Spearman {quality['spearman']:.3f} (opposite sides"
            f" {quality['spearman_cross']:.3f}), Pearson {quality['pearson']:.3f}"
        )
        if "spearman_expected" in quality:
            ratio, expected = quality["cross_ratio"], quality["cross_ratio_expected"]
            line += f"; expected cost: Spearman {quality['spearman_expected']:.3f}" + (
                f", cross/same-side {ratio:.2f} (expected {expected:.2f})"
                if ratio is not None and expected is not None
                else ""
            )
        return line

    def planning_oracles(
        self, encode, distance, gamma, *, problems, action_norm, grid_step=None, bf16=False
    ):
        """The simulator itself and exact geodesics, of the door-open world. With ``noise`` σ > 0
        on :data:`~torchrl_jepa.tasks.wall.particles.PARTICLES` noise particles, so that rows
        (a)-(c) minimise the expected cost over the step noise
        (:func:`~torchrl_jepa.tasks.wall.particles.expected_cost_oracles`); at σ = 0 the
        deterministic oracles. A closed door (``door_closed``) changes no plan's ranking, so it
        is left out (:mod:`~torchrl_jepa.tasks.wall.oracles`)."""
        from torchrl_jepa.tasks.wall import oracles, particles

        table = oracles.LearnedDistanceTable(encode, distance, grid_step=grid_step or 1.0)
        layout = tuple(problems.layouts[0].tolist())
        truth = Oracles(
            oracles.read_wall_state,
            oracles.TrueWallDynamics(self.action_bound),
            oracles.STATE_DIM,
            oracles.GeodesicCost(),
            oracles.DiscountedValueCost(gamma, action_norm),  # an action is a step, in px
            table,
            table.interpolation_error(problems.goal[0], layout),
            "px",
        )
        if self.noise > 0:
            return particles.expected_cost_oracles(truth, self.action_bound, self.noise)
        return truth

    def prediction_rollouts(self, split, problems, candidates, horizon, seed, action_std=None):
        """Heading random walks (the data's actions) or Gaussian actions (``action_std``) from
        the starts of ``sample_tasks`` problems on the ``split`` layouts, with the task's step
        noise and the door open; the goals are the problems' goals (in the other room)."""
        from torchrl_jepa.tasks.wall.collect import candidate_rollouts

        gen = torch.Generator().manual_seed(seed)
        layouts, start, goal = sample_tasks(problems, gen, self.layouts(split))
        positions, actions, kinds = candidate_rollouts(
            self.preset, layouts, start, candidates, horizon, seed, self.noise, action_std
        )
        frame_layouts = layouts[:, None, None].expand(*positions.shape)
        pixels = wall.render(positions.reshape(-1, 2), frame_layouts.reshape(-1, 2))
        frames = TensorDict(
            {"pixels": pixels.reshape(*positions.shape[:-1], *pixels.shape[1:])},
            batch_size=positions.shape[:-1],
        )
        goals = TensorDict({"pixels": wall.render(goal, layouts)}, batch_size=[problems])
        return Rollouts(frames, actions, goals, kinds, wall.STEP_KINDS)

    def wall_step_weights(self, window, weight):
        """``weight`` for the steps the middle wall stopped or that went through the door
        (:func:`~torchrl_jepa.tasks.wall.sim.step_kinds`, read from the window's ``position``,
        ``action`` and ``layout``), 1 elsewhere. Noise-free steps only: with step noise the
        data does not say what a step tried (the config refuses the pair)."""
        if self.noise > 0:
            raise ValueError(
                f"wall step weights need noise-free steps (a step's noise is not in the data),"
                f" got task.noise={self.noise}"
            )
        position, action, layout = (window.get(k) for k in ("position", "action", "layout"))
        intended = wall.clip_action_norm(action[:, :-1].to(position.dtype), self.preset.max_norm)
        kinds = wall.step_kinds(position[:, :-1], position[:, 1:], intended, layout[:, :-1])
        layout_decides = (kinds == wall.STEP_KINDS.index("wall")) | (
            kinds == wall.STEP_KINDS.index("door")
        )
        weights = torch.ones(window.shape, dtype=torch.float32, device=position.device)
        weights[:, :-1] = torch.where(layout_decides, float(weight), 1.0)
        return weights

    def probe_targets(self) -> tuple[str, ...]:
        return ("position",) if self.layout == "fixed" else ("position", "layout")

    def plot_trajectories(self, result, path, title=""):
        from torchrl_jepa.tasks.wall.plots import plot_wall_trajectories

        return plot_wall_trajectories(
            result.positions, result.layouts, result.goals, result.success, path, title=title
        )

    def plot_value(self, encode, distance, path):
        from torchrl_jepa.tasks.wall.plots import plot_value_landscape

        layout = self.layouts("eval")[0]
        goals = torch.tensor([[12.0, 12.0], [50.0, 50.0], [50.0, 20.0]])
        return plot_value_landscape(encode, distance, layout, goals, path, step=2.0)


def wall_task(name: str, planner: MPPIConfig) -> Callable[..., Task]:
    """The factory of the Wall task ``name`` (a :data:`~torchrl_jepa.tasks.wall.sim.PRESETS` entry)
    planned with ``planner``."""

    def make(**options: Any) -> Task:
        preset = wall.get_preset(name)
        task = WallTask(
            name=name,
            in_channels=2,
            proprio_dim=0,
            action_bound=preset.max_norm,
            episode_length=preset.episode_length,
            data_length=64,
            planner_preset=planner.name,
            vcreg_over="batch",
        )
        return task.with_options(**options)

    return make
