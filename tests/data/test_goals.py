"""Trajectory goals (HILP's relabelling) as a replay-buffer transform, and L_VF's goal column."""

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_jepa.data import TrajectoryGoals
from torchrl_jepa.models import StateEncoder, make_distance
from torchrl_jepa.objectives import ValueDistanceLoss

N, F = 50, 65  # trajectories, frames per trajectory


def _frames(n: int = N, f: int = F) -> TensorDict:
    index = torch.arange(n * f)
    return TensorDict(
        {
            "pixels": (index % 251).to(torch.uint8)[:, None, None, None].expand(-1, 2, 4, 4),
            "episode": index // f,
            "step": index % f,
        },
        batch_size=[n * f],
    )


def _goals(gamma=0.93, p_traj=0.625, p_future=0.0, seed=0, data=None):
    data = _frames() if data is None else data
    gen = torch.Generator().manual_seed(seed)
    return TrajectoryGoals(data, F, gamma, p_traj, p_future, keys=("pixels",), generator=gen)


def _states(count: int, max_step: int = F - 1, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return torch.randint(N, (count,), generator=g), torch.randint(
        max_step + 1, (count,), generator=g
    )


def test_geometric_goals_are_later_frames_of_the_same_trajectory():
    gamma = 0.8
    episode, step = _states(40_000, max_step=F - 1 - 50)  # P(offset > 50) = 0.8^50 ~ 1e-5
    idx = _goals(gamma, p_traj=1.0).goal_indices(episode, step)
    assert torch.equal(idx // F, episode), "same trajectory"
    offset = idx % F - step
    assert (offset >= 1).all(), "strictly later"
    # Geometric(1 - gamma) on {1, 2, ...}: P(k) = gamma^(k-1) (1 - gamma), mean 1 / (1 - gamma)
    for k in (1, 2, 5, 10):
        expected = gamma ** (k - 1) * (1 - gamma)
        observed = (offset == k).float().mean().item()
        assert abs(observed - expected) < 4 * math.sqrt(expected * (1 - expected) / len(offset))
    assert offset.float().mean().item() == pytest.approx(1 / (1 - gamma), rel=0.05)


def test_geometric_offsets_are_clipped_to_the_last_frame():
    episode = torch.zeros(2000, dtype=torch.long)
    step = torch.full((2000,), F - 3)
    idx = _goals(0.99, p_traj=1.0).goal_indices(episode, step)
    assert set((idx % F).tolist()) <= {F - 2, F - 1} and (idx % F == F - 1).float().mean() > 0.9
    last = _goals(0.9, p_traj=1.0).goal_indices(episode[:5], torch.full((5,), F - 1))
    assert (last % F == F - 1).all(), "the last state's goal is itself"


def test_uniform_future_goals():
    episode, step = _states(30_000)
    idx = _goals(p_traj=0.0, p_future=1.0).goal_indices(episode, step)
    assert torch.equal(idx // F, episode)
    goal_step = idx % F
    inner = step < F - 1
    assert (goal_step[inner] > step[inner]).all() and (goal_step[~inner] == F - 1).all()
    # uniform over step+1 .. F-1: the mean position in that range is the middle
    s0 = step == 10
    later = goal_step[s0] - 10
    assert later.min() == 1 and later.max() == F - 1 - 10
    assert later.float().mean().item() == pytest.approx((1 + F - 1 - 10) / 2, rel=0.06)


def test_mix_fractions():
    episode, step = _states(40_000, max_step=F - 2)
    idx = _goals(p_traj=0.625).goal_indices(episode, step)
    same = (idx // F == episode) & (idx % F > step)
    # 0.625 trajectory goals + random goals that happen to land later in the same trajectory
    chance = 0.375 * (1 / N) * 0.5
    assert same.float().mean().item() == pytest.approx(0.625 + chance, abs=0.01)
    everywhere = torch.bincount(idx // F, minlength=N).float()
    assert everywhere.min() > 0, "random goals cover the dataset"


def _with_layouts(layout_of_trajectory: torch.Tensor) -> TensorDict:
    data = _frames()
    data.set("layout", layout_of_trajectory.repeat_interleave(F, dim=0))
    return data


def test_random_goals_from_the_state_s_own_layout():
    # 50 trajectories over 7 layouts (2-D ids as the Wall's), one layout with a single trajectory
    layout_id = torch.tensor([0] * 12 + [1] * 9 + [2] * 8 + [3] * 8 + [4] * 6 + [5] * 6 + [6])
    layouts = torch.stack([layout_id * 3, 40 - layout_id], -1)[torch.randperm(N)]
    gen = torch.Generator().manual_seed(0)
    goals = TrajectoryGoals(
        _with_layouts(layouts), F, 0.9, 0.0, 0.0, generator=gen, layout_key="layout"
    )
    episode, step = _states(60_000)
    idx = goals.goal_indices(episode, step)
    goal_traj = idx // F
    assert torch.equal(layouts[goal_traj], layouts[episode]), "always the state's own layout"
    for e in range(N):  # uniform over the layout's trajectories, itself included, and its frames
        mates = (layouts == layouts[e]).all(-1).nonzero().squeeze(-1)
        mine = episode == e
        counts = torch.bincount(goal_traj[mine], minlength=N)[mates].float()
        expected = mine.sum().item() / len(mates)
        assert (counts - expected).abs().max() < 5 * math.sqrt(expected) + 1
    alone = (layouts == torch.tensor([18, 34])).all(-1).nonzero().item()  # layout 6's one
    assert torch.equal(goal_traj[episode == alone], episode[episode == alone])
    frames = torch.bincount(idx % F, minlength=F).float()
    assert frames.min() > 0.8 * frames.mean(), "any frame of the trajectory, earlier ones too"


def test_one_layout_draws_from_the_whole_dataset():
    data = _with_layouts(torch.tensor([[7, 30]]).expand(N, 2))
    episode, step = _states(20_000)
    idx = TrajectoryGoals(data, F, 0.9, 0.0, 0.0, layout_key="layout").goal_indices(episode, step)
    per_trajectory = torch.bincount(idx // F, minlength=N).float()
    assert per_trajectory.min() > 0.7 * per_trajectory.mean()


def test_bad_layout_key():
    with pytest.raises(KeyError, match="layout_key 'layout' is not in the data"):
        TrajectoryGoals(_frames(), F, 0.9, layout_key="layout")
    data = _with_layouts(torch.arange(N)[:, None].expand(N, 2).clone())
    data["layout"][3] = 999  # one frame of trajectory 0 in another layout
    with pytest.raises(ValueError, match="'layout' must be constant along each trajectory"):
        TrajectoryGoals(data, F, 0.9, layout_key="layout")


def test_bad_options():
    data = _frames()
    with pytest.raises(ValueError, match="p_trajgoal \\+ p_futuregoal must be <= 1"):
        TrajectoryGoals(data, F, 0.9, 0.7, 0.5)
    with pytest.raises(ValueError, match="gamma must lie in \\(0, 1\\)"):
        TrajectoryGoals(data, F, 1.0)
    with pytest.raises(ValueError, match="not whole trajectories of 64 frames"):
        TrajectoryGoals(data, 64, 0.9)
    with pytest.raises(KeyError, match="goal keys \\['velocity'\\]"):
        TrajectoryGoals(data, F, 0.9, keys=("velocity",))
    shuffled = data[torch.randperm(len(data), generator=torch.Generator().manual_seed(0))]
    with pytest.raises(ValueError, match="trajectory-major"):
        TrajectoryGoals(shuffled, F, 0.9)


def test_transform_adds_goal_frames_with_their_indices():
    data = _frames()
    window = data.reshape(N, F)[:4, 10:27]  # [4, 17] windows
    out = _goals(data=data)(window.clone())
    goal = out["goal"]
    assert goal.batch_size == window.batch_size
    flat = goal["episode"] * F + goal["step"]
    assert torch.equal(goal["pixels"], data["pixels"][flat]), "the frames at the goal indices"
    a = _goals(seed=3, data=data)(window.clone())["goal", "step"]
    b = _goals(seed=3, data=data)(window.clone())["goal", "step"]
    assert torch.equal(a, b), "seeded"


def test_replay_buffer_windows_carry_goals(tmp_path):
    from torchrl_jepa import get_task, load_dataset, save_dataset

    task = get_task("wb", layout="random")
    data, meta = task.generate(8, seed=0, length=20, progress=False)
    ds = load_dataset(save_dataset(data, meta, tmp_path / "d"))
    gen = torch.Generator().manual_seed(0)
    rb = ds.replay_buffer(6, 5, generator=gen)
    rb.append_transform(ds.trajectory_goals(0.9, p_trajgoal=1.0, generator=gen))
    batch = rb.sample()
    assert batch["goal"].batch_size == torch.Size([6, 5])
    assert torch.equal(batch["goal", "episode"], batch["episode"])
    later = batch["goal", "step"] > batch["step"]
    assert (later | (batch["step"] == 20)).all()
    flat = batch["goal", "episode"] * 21 + batch["goal", "step"]
    assert torch.equal(batch["goal", "pixels"], ds.data["pixels"][flat])


def _encoder():
    torch.manual_seed(0)
    return StateEncoder(in_channels=2, widths=(8, 16, 16, 16), latent_dim=32)


def test_value_loss_goal_column_matches_its_definition():
    enc = _encoder()
    dist = make_distance("euclidean", 32)
    gen = torch.Generator()
    loss = ValueDistanceLoss(
        enc,
        dist,
        num_random_goals=2,
        target_encoder=False,
        reduction="none",
        gamma=0.9,
        generator=gen,
    )
    loss.set_keys(goal="goal")  # own goals are opt-in
    data = TensorDict(
        {
            "pixels": torch.randint(0, 256, (3 * 9, 2, 64, 64), dtype=torch.uint8),
            "episode": torch.arange(27) // 9,
            "step": torch.arange(27) % 9,
        },
        batch_size=[27],
    )
    window = data.reshape(3, 9)[:, :5]
    goals = TrajectoryGoals(
        data, 9, 0.9, p_trajgoal=1.0, generator=torch.Generator().manual_seed(1)
    )
    td = goals(window.clone())
    gen.manual_seed(0)
    per_term = loss(td)["loss_value"]
    assert per_term.shape == (3, 4, 1 + 2 + 1)
    enc.train()
    with torch.no_grad():
        z = enc(td["pixels"])
        zg = enc(td["goal", "pixels"][:, :-1])
    v = -dist(z[:, :-1], zg)
    v_next = -dist(z[:, 1:], zg)
    cost = (td["goal", "step"][:, :-1] != td["step"][:, :-1]).float()
    x = -cost + 0.9 * v_next - v
    expected = torch.where(x < 0, 0.2, 0.8) * x**2
    assert torch.allclose(per_term[..., -1], expected, atol=1e-5)
    # the other columns (last state, the same random goals) do not change when goals are added
    gen.manual_seed(0)
    no_goal = loss(window.clone())["loss_value"]
    assert no_goal.shape == (3, 4, 3)
    assert torch.allclose(per_term[..., :3], no_goal, atol=1e-6)
    # without the key set, a "goal" entry is not read
    loss.set_keys(goal=None)
    gen.manual_seed(0)
    assert loss(td)["loss_value"].shape == (3, 4, 3)


def test_value_loss_rejects_misshaped_goals():
    loss = ValueDistanceLoss(
        _encoder(), make_distance("euclidean", 32), num_random_goals=1, target_encoder=False
    )
    td = TensorDict(
        {
            "pixels": torch.zeros(2, 4, 2, 64, 64, dtype=torch.uint8),
            "episode": torch.zeros(2, 4, dtype=torch.long),
            "step": torch.arange(4).expand(2, 4),
        },
        batch_size=[2, 4],
    )
    td["goal"] = TensorDict({"pixels": torch.zeros(2, 4, 2, 64, 64, dtype=torch.uint8)}, [2, 4])
    loss.set_keys(goal="goal")
    with pytest.raises(KeyError, match="episode"):
        loss(td)
