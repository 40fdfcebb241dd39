"""The predictor's quality where the planner reads it: Wall rollouts on the true dynamics and the
measures of :mod:`torchrl_jepa.experiment.prediction_quality`, checked against the oracle model
(exact), a model that ignores the walls (wrong only where it meets them) and one that never
moves (no better than standing still)."""

import pytest
import torch
from torch import nn

from torchrl_jepa import get_task
from torchrl_jepa.experiment import prediction_quality, rollout_quality
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.oracles import TrueWallDynamics, read_wall_state


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    yield


class Flat(nn.Module):
    """A ``[B, D]`` model applied over any leading dims."""

    def __init__(self, step):
        super().__init__()
        self.step = step

    def forward(self, z, a):
        return self.step(z.reshape(-1, z.shape[-1]), a.reshape(-1, a.shape[-1])).reshape(z.shape)


def position_distance(x, y):  # the oracle latent's (x, y), Euclidean
    return torch.linalg.vector_norm(x[..., :2] - y[..., :2], dim=-1)


class FreeSpace(nn.Module):
    """The Wall's step without its walls: ``p + clip(a)``."""

    def __init__(self, bound):
        super().__init__()
        self.bound = bound

    def forward(self, z, a):
        step = wall.clip_action_norm(a, self.bound)
        return torch.cat([z[..., :2] + step, z[..., 2:]], -1)


def _quality(task, predictor, **kw):
    return prediction_quality(
        task, read_wall_state, predictor, position_distance, problems=6, candidates=8,
        horizon=24, seed=3, **kw,
    )  # fmt: skip


def test_wall_rollouts_follow_the_simulator_on_their_split():
    task = get_task("wb", layout="random")
    r = task.prediction_rollouts("eval", 4, 3, 10, seed=1)
    assert r.frames.batch_size == (4, 3, 11) and r.actions.shape == (4, 3, 10, 2)
    assert r.goals.batch_size == (4,)
    state = read_wall_state(r.frames["pixels"].reshape(-1, 2, 64, 64)).reshape(4, 3, 11, -1)
    layouts = state[..., 2:4].long()
    pool = {tuple(x) for x in task.layouts("eval").tolist()}
    assert {tuple(x) for x in layouts.reshape(-1, 2).tolist()} <= pool
    assert not {tuple(x) for x in task.layouts("train").tolist()} & pool
    # each step is the simulator's step from the previous position (read back within ~0.2 px)
    nxt = wall.step_positions(
        state[:, :, :-1, :2].reshape(-1, 2), r.actions.reshape(-1, 2),
        layouts[:, :, 1:].reshape(-1, 2), task.preset.max_norm,
    )  # fmt: skip
    assert (nxt - state[:, :, 1:, :2].reshape(-1, 2)).abs().max() < 0.5
    # the K candidates of a problem share its start, not their actions; the same seed, the same
    assert torch.equal(r.frames["pixels"][:, 0, 0], r.frames["pixels"][:, 2, 0])
    assert not torch.equal(r.actions[:, 0], r.actions[:, 1])
    again = task.prediction_rollouts("eval", 4, 3, 10, seed=1)
    assert torch.equal(again.frames["pixels"], r.frames["pixels"])
    assert torch.equal(again.actions, r.actions)
    assert not torch.equal(task.prediction_rollouts("eval", 4, 3, 10, seed=2).actions, r.actions)


def test_planner_like_candidates_are_gaussian_clipped_to_the_bound():
    task = get_task("wb", layout="random")
    a = task.prediction_rollouts("train", 8, 16, 20, seed=0, action_std=1.0).actions
    norms = torch.linalg.vector_norm(a, dim=-1)
    assert norms.max() <= task.preset.max_norm + 1e-5 and norms.min() < 0.5
    assert a.std().item() == pytest.approx(1.0, abs=0.05)  # std 1 < bound 3.6: rarely clipped
    step = torch.nn.functional.cosine_similarity(a[:, :, 1:], a[:, :, :-1], dim=-1).mean()
    assert abs(step.item()) < 0.1  # independent steps, where the data's walks keep their heading
    walks = task.prediction_rollouts("train", 8, 16, 20, seed=0).actions
    keep = torch.nn.functional.cosine_similarity(walks[:, :, 1:], walks[:, :, :-1], dim=-1)
    assert keep.mean() > 0.8
    clipped = task.prediction_rollouts("train", 2, 4, 5, seed=0, action_std=50.0).actions
    assert torch.allclose(
        torch.linalg.vector_norm(clipped, dim=-1), torch.full((2, 4, 5), task.preset.max_norm)
    )
    with pytest.raises(ValueError, match="action_std must be > 0"):
        task.prediction_rollouts("train", 2, 4, 5, seed=0, action_std=0.0)


def test_the_oracle_is_exact_and_ranks_the_candidates_as_the_truth():
    task = get_task("wb", layout="random")
    q = _quality(task, Flat(TrueWallDynamics(task.action_bound)))
    assert q["problems"] == 6 and q["candidates"] == 8 and q["horizon"] == 24
    for split in ("train", "eval"):
        r = q[split]
        assert len(r["error"]) == len(r["displacement"]) == 24
        assert r["error_last"] < 0.5 and r["relative_error"] < 0.05, r
        assert r["displacement_last"] > 10  # the walks do move
        assert r["cost_spearman"] > 0.99 and r["choice_rank"] == 0.0


def test_wrong_models_score_as_wrong_as_they_are():
    task = get_task("wb", layout="random")
    still = _quality(task, Flat(lambda z, a: z))  # never moves: the error is the displacement
    for split in ("train", "eval"):
        r = still[split]
        assert r["relative_error"] == pytest.approx(1.0)
        assert r["error"] == pytest.approx(r["displacement"])
        assert r["cost_spearman"] == 0.0  # every candidate costs the same
    free = _quality(task, FreeSpace(task.action_bound))["eval"]  # walks through walls
    exact = _quality(task, Flat(TrueWallDynamics(task.action_bound)))["eval"]
    assert exact["error_last"] < 0.5 < free["error_last"]
    assert free["relative_error"] < 1.0  # right in free space, so better than standing still


def test_a_task_without_rollouts_has_no_measure_and_bad_sizes_are_named():
    assert prediction_quality(get_task("maze"), None, nn.Identity(), None) == {}
    task = get_task("wb")
    with pytest.raises(ValueError, match="candidates must be >= 1, got 0"):
        prediction_quality(task, read_wall_state, None, None, candidates=0)
    with pytest.raises(ValueError, match="splits must be among"):
        prediction_quality(task, read_wall_state, None, None, splits=("test",))
    z, g, a = torch.zeros(2, 3, 5, 4), torch.zeros(2, 4), torch.zeros(2, 3, 4, 2)
    with pytest.raises(ValueError, match="T \\+ 1 = 5 states per candidate, got 4"):
        rollout_quality(z[:, :, :4], g, a, None, None)
    with pytest.raises(ValueError, match="K >= 2"):
        rollout_quality(z[:, :1], g, a[:, :1], None, None)
    with pytest.raises(ValueError, match="z_goal must have shape \\[2, 4\\], got \\[2, 3\\]"):
        rollout_quality(z, g[:, :3], a, None, None)
    with pytest.raises(ValueError, match="the same n, K"):
        rollout_quality(z, g, a[:1], None, None)


def test_on_data_layouts_evaluates_where_the_data_was_drawn():
    task = get_task("wb", layout="random")
    data = task.on_data_layouts()
    train, held_out = task.layouts("train"), task.layouts("eval")
    assert torch.equal(data.layouts("eval"), train) and torch.equal(data.layouts("train"), train)
    pool = {tuple(x) for x in train.tolist()}
    problems = data.evaluation_problems(40, seed=5)
    assert {tuple(x) for x in problems.layouts.tolist()} <= pool
    assert not {tuple(x) for x in task.evaluation_problems(40, seed=5).layouts.tolist()} & pool
    assert (data.name, data.layout, data.noise) == (task.name, task.layout, task.noise)
    assert data.on_data_layouts().layouts("eval").shape == train.shape  # idempotent
    assert type(data.on_data_layouts()) is type(data)
    assert held_out.shape != train.shape
    maze = get_task("maze")
    maze_data = maze.on_data_layouts()
    assert all(
        any((c == t).all() for t in maze.layouts("train"))
        for c in maze_data.evaluation_problems(6, seed=0).layouts
    )


def test_step_kinds_say_what_the_wall_did_to_each_step():
    layouts = torch.tensor([[30, 32]]).expand(5, 2)  # wall at x = 30, door at y in [27.5, 36.5]
    before = torch.tensor([[10.0, 10.0], [2.0, 10.0], [26.0, 10.0], [27.0, 32.0], [26.0, 32.0]])
    actions = torch.tensor([[2.0, 1.0], [-3.0, 0.0], [3.0, 0.0], [3.5, 0.0], [3.0, 0.0]])
    after = wall.step_positions(before, actions, layouts, 3.6)
    kinds = wall.step_kinds(before, after, actions, layouts)
    names = [wall.STEP_KINDS[k] for k in kinds.tolist()]
    # free; into the left border; into the wall's face; through the door; into the door (no side change)
    assert names == ["free", "border", "wall", "door", "free"]
    shut = wall.step_positions(
        before[3:4], actions[3:4], layouts[:1], 3.6, None, torch.tensor([False])
    )
    assert (
        wall.STEP_KINDS[int(wall.step_kinds(before[3:4], shut, actions[3:4], layouts[:1]))]
        == "wall"
    )


def test_one_step_errors_tell_the_walls_from_free_space():
    task = get_task("wb", layout="random")
    r = task.prediction_rollouts("eval", 6, 8, 24, seed=3)
    assert r.kind_names == wall.STEP_KINDS and r.step_kind.shape == (6, 8, 24)
    counts = torch.bincount(r.step_kind.reshape(-1), minlength=4)
    assert counts[0] > counts[1:].sum() and (counts[1:] > 0).all(), counts  # walls are met
    exact = _quality(task, Flat(TrueWallDynamics(task.action_bound)))["eval"]["one_step"]
    free = _quality(task, FreeSpace(task.action_bound))["eval"]["one_step"]
    for name in wall.STEP_KINDS:
        assert exact[name]["count"] == free[name]["count"] > 0
    for name in ("free", "wall", "door"):  # the oracle: right on these kinds of step (at the
        assert exact[name]["error"] < 0.5  # border its read-back of the clipped blob is off)
    assert exact["border"]["error"] < free["border"]["error"] / 2
    assert free["free"]["error"] < 0.5 and free["door"]["error"] < 0.5  # no wall met: right
    # stopped by a wall it does not know: it moves on, about a free step off (the stop's share)
    for name in ("border", "wall"):
        assert free[name]["error"] > 1.0 and free[name]["relative"] > 0.4, free[name]
        assert free[name]["displacement"] < free["free"]["displacement"]  # a stopped step is short
    assert exact["free"]["relative"] == pytest.approx(
        exact["free"]["error"] / exact["free"]["displacement"]
    )
    with pytest.raises(ValueError, match="step_kind must have shape \\[6, 8, 24\\]"):
        z = torch.zeros(6, 8, 25, 4)
        rollout_quality(z, z[:, 0, 0], r.actions, None, None, r.step_kind[:, :, 1:], ("free",))
