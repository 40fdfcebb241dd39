"""The stochastic Wall (``task.noise``, ``task.door_closed``): the step noise's statistics, closed
doors in the data and in evaluation, today's task bit for bit at 0, the dataset's and the run's
identity, validation and determinism per seed."""

import pytest
import torch

from torchrl_jepa.data.format import DatasetSettingsError
from torchrl_jepa.experiment import ConfigError, load_config
from torchrl_jepa.experiment.identity import differing_keys
from torchrl_jepa.planners.mpc import MPCResult
from torchrl_jepa.tasks import get_task
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.collect import generate_wall_trajectories
from torchrl_jepa.tasks.wall.env import WallBatchEnv, sample_tasks


def _arrays(data) -> dict[str, torch.Tensor]:
    return {k: v for k, v in data.items(include_nested=True, leaves_only=True)}


def _interior(positions: torch.Tensor, layouts: torch.Tensor, margin: float) -> torch.Tensor:
    """bool [...]: at least ``margin`` px from the border and the wall (no step can collide)."""
    x, y = positions[..., 0], positions[..., 1]
    lo, hi = wall.FREE_LO + margin, wall.FREE_HI - margin
    away = (x - layouts[..., 0].float()).abs() > wall.WALL_THICKNESS / 2 + margin
    return (x > lo) & (x < hi) & (y > lo) & (y < hi) & away


def _residuals(data, margin: float) -> torch.Tensor:
    """Executed minus commanded steps ``[N, 2]`` from frames ``margin`` px inside a room."""
    frames = len(data) // (int(data["step"].max()) + 1)
    pos = data["position"].reshape(frames, -1, 2)
    act = data["action"].reshape(frames, -1, 2)[:, :-1]
    lay = data["layout"].reshape(frames, -1, 2)[:, :-1]
    step = pos[:, 1:] - pos[:, :-1] - act
    return step[_interior(pos[:, :-1], lay, margin)]


def test_env_step_noise_has_the_configured_statistics():
    sigma, n = 0.5, 500
    env = WallBatchEnv(n, preset="ws", seed=0, noise=sigma)
    gen = torch.Generator().manual_seed(1)
    layouts = torch.tensor([wall.PLDM_LAYOUT]).expand(n, 2)
    start, goal = wall.sample_start_goal(layouts, gen, margin=6.0)
    td = env.reset_to(layouts, start, goal)
    residuals = []
    for _ in range(20):
        action = wall.clip_action_norm(torch.randn(n, 2, generator=gen), 1.8)
        before = td["position"]
        td = env.step(td.set("action", action))["next"]
        keep = _interior(before, layouts, 1.8 + 5 * sigma)  # no step from here can collide
        residuals.append((td["position"] - before - action)[keep])
    eps = torch.cat(residuals)
    assert len(eps) > 5000
    assert eps.mean(0).abs().max() < 0.02  # measured: 0.004, -0.005 (std error 0.005)
    assert torch.allclose(eps.std(0), torch.full((2,), sigma), rtol=0.03)  # measured 0.494, 0.500
    assert env.solvable is None, "no door can close: every episode is solvable"


def test_data_step_noise_has_the_configured_statistics_and_goes_through_the_walls_rules():
    sigma = 0.4
    data, _ = generate_wall_trajectories("wb", 128, seed=0, length=32, progress=False, noise=sigma)
    eps = _residuals(data, margin=3.6 + 5 * sigma)
    assert len(eps) > 1200  # measured: 1528 steps
    assert eps.mean(0).abs().max() < 0.05  # measured: -0.016, 0.005 (std error 0.010)
    assert torch.allclose(eps.std(0), torch.full((2,), sigma), rtol=0.08)  # measured 0.403, 0.391
    assert wall.is_free(data["position"], data["layout"]).all(), "never ends inside a wall"
    clean, _ = generate_wall_trajectories("wb", 32, seed=0, length=32, progress=False)
    assert _residuals(clean, margin=3.6).abs().max() < 1e-5, "no noise: the commanded step"


def test_no_noise_and_no_door_give_todays_data_and_env_bit_for_bit():
    pool = get_task("wb", layout="random").layouts("train")
    today, stats = generate_wall_trajectories(
        "wb", 24, seed=3, length=8, progress=False, layouts=pool
    )
    zero, zero_stats = generate_wall_trajectories(
        "wb", 24, seed=3, length=8, progress=False, layouts=pool, noise=0.0, door_closed=0.0
    )
    a, b = _arrays(today), _arrays(zero)
    assert a.keys() == b.keys() and "door_open" not in a
    assert all(torch.equal(a[k], b[k]) for k in a) and stats == zero_stats
    task = get_task("wb")
    assert task == get_task("wb", noise=0.0, door_closed=0.0)
    problems = task.evaluation_problems(6, seed=4)
    envs = [WallBatchEnv(6, preset="wb", seed=9), task.make_env(problems, seed=9)]
    tds = [env.reset_to(problems.layouts, problems.start, problems.goal) for env in envs]
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        action = 3 * torch.randn(6, 2, generator=gen)
        tds = [
            env.step(td.set("action", action))["next"] for env, td in zip(envs, tds, strict=True)
        ]
        assert torch.equal(tds[0]["position"], tds[1]["position"])
        assert torch.equal(tds[0]["pixels"], tds[1]["pixels"])


def test_closed_doors_match_p_in_the_data_and_never_let_a_trajectory_cross():
    p, n, length = 0.3, 400, 24
    data, stats = generate_wall_trajectories(
        "wb", n, seed=1, length=length, progress=False, door_closed=p
    )
    door = data["door_open"].reshape(n, length + 1)
    assert data["door_open"].dtype == torch.bool and (door == door[:, :1]).all()
    closed = ~door[:, 0]
    assert stats["door_closed_count"] == int(closed.sum())
    assert abs(closed.float().mean() - p) < 0.07  # measured 0.305 (binomial std 0.023)
    pos = data["position"].reshape(n, length + 1, 2)
    side = wall.side_of_wall(pos, data["layout"].reshape(n, length + 1, 2))
    assert (side[closed] == side[closed, :1]).all(), "a closed-door trajectory never changes side"
    crossed = side[:, 0] != side[:, -1]
    assert crossed[~closed].float().mean() > 0.45  # the open-door half crosses, as today
    open_world, _ = generate_wall_trajectories("wb", n, seed=1, length=length, progress=False)
    same = torch.equal(pos[~closed], open_world["position"].reshape(n, length + 1, 2)[~closed])
    assert same, "the door is drawn after the trajectories: the open-door ones are today's"


def test_a_closed_door_in_evaluation_is_a_solid_wall_and_unsolvable():
    n, p = 400, 0.25
    layouts = torch.tensor([wall.PLDM_LAYOUT]).expand(n, 2)
    start = torch.tensor([[26.0, 10.0]]).expand(n, 2)  # left of the door, facing it
    goal = torch.tensor([[40.0, 10.0]]).expand(n, 2)
    env = WallBatchEnv(n, preset="wb", seed=5, door_closed=p)
    td = env.reset_to(layouts, start, goal)
    closed = ~env.door_open
    assert abs(closed.float().mean() - p) < 0.07  # measured 0.2525 (binomial std 0.022)
    assert torch.equal(env.solvable, ~closed)
    for _ in range(4):  # 14 px straight to the goal, through the door
        td = env.step(td.set("action", torch.tensor([[3.5, 0.0]]).expand(n, 2)))["next"]
    x = td["position"][:, 0]
    assert (x[closed] < wall.PLDM_LAYOUT[0]).all() and (x[~closed] > wall.PLDM_LAYOUT[0]).all()
    assert td["is_success"][~closed].all() and not td["is_success"][closed].any()
    assert torch.equal(td["pixels"][0, 1], td["pixels"][-1, 1]), "the frame shows it open"


def test_evaluation_metrics_report_the_solvable_episodes():
    def result(solvable):
        e = 4
        success = torch.tensor([True, False, False, True])
        return MPCResult(success, torch.tensor([3, -1, -1, 5]), torch.zeros(e),
                         torch.zeros(e, 2, 2), torch.zeros(e, 2), torch.zeros(e, 2), 0.0, 1, 8,
                         solvable=solvable)  # fmt: skip

    m = result(torch.tensor([True, False, True, True])).metrics()
    assert m["success_rate"] == 0.5 and m["solvable_fraction"] == 0.75
    assert m["success_rate_solvable"] == pytest.approx(2 / 3)
    assert result(torch.zeros(4, dtype=torch.bool)).metrics()["success_rate_solvable"] is None
    assert "solvable_fraction" not in result(None).metrics()
    task = get_task("ws", door_closed=0.5)
    problems = task.evaluation_problems(3, seed=0)
    env = task.make_env(problems, seed=0)
    task.reset(env, problems)
    assert env.solvable is not None and env.solvable.shape == (3,)


@pytest.mark.parametrize(
    ("option", "message"),
    [
        ({"noise": -1}, "task.noise must be >= 0, got -1"),
        ({"door_closed": 1.5}, r"task.door_closed must lie in \[0, 1\], got 1.5"),
    ],
)
def test_bad_options_name_the_full_key(option, message):
    with pytest.raises(ConfigError, match=message):
        load_config({"task": {"name": "ws", **option}})


def test_dataset_names_meta_and_run_identity():
    today = get_task("ws")
    noisy, door = get_task("ws", noise=0.5), get_task("ws", door_closed=0.2)
    assert today.dataset_name(1000, 64, 0) == "ws-fixed-n1000-len64-seed0"
    assert get_task("ws", noise=0.0, door_closed=0.0).label == today.label == "ws-fixed"
    names = {t.dataset_name(1000, 64, 0) for t in (today, noisy, door)}
    assert len(names) == 3 and noisy.label == "ws-fixed-noise0.5"
    assert get_task("ws", noise=0.5, door_closed=0.2).label == "ws-fixed-noise0.5-door_closed0.2"
    data, meta = noisy.generate(4, seed=0, length=4, progress=False)
    assert meta["noise"] == 0.5 and "door_closed" not in meta
    noisy.check_meta(meta, "d")
    with pytest.raises(DatasetSettingsError, match=r"noise 0.5 \(want 0.0\)"):
        today.check_meta(meta, "d")
    _, plain = today.generate(4, seed=0, length=4, progress=False)
    assert "noise" not in plain and "door_closed" not in plain
    with pytest.raises(DatasetSettingsError, match=r"door_closed 0.0 \(want 0.2\)"):
        door.check_meta(plain, "d")
    stored = {"task.name": "ws", "task.layout": "fixed"}  # a run stored before the options
    new = {**stored, "task.noise": 0.0, "task.door_closed": 0.0}
    assert differing_keys(stored, new) == []
    assert differing_keys(stored, {**new, "task.noise": 0.5}) == ["task.noise"]


def test_noise_and_doors_are_deterministic_per_seed():
    def data(seed):
        out, _ = generate_wall_trajectories(
            "ws", 16, seed=seed, length=8, progress=False, noise=0.3, door_closed=0.5
        )
        return _arrays(out)

    a, b, c = data(0), data(0), data(1)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not torch.equal(a["position"], c["position"])

    env = WallBatchEnv(8, noise=0.3, door_closed=0.5)
    layouts, start, goal = sample_tasks(8, torch.Generator().manual_seed(2))

    def rollout(seed):
        env.set_seed(seed)
        td = env.reset_to(layouts, start, goal)
        for _ in range(5):
            td = env.step(td.set("action", torch.ones(8, 2)))["next"]
        return td["position"], env.door_open

    first = rollout(3)
    assert all(torch.equal(x, y) for x, y in zip(first, rollout(3), strict=True))
    assert not torch.equal(first[0], rollout(4)[0])
