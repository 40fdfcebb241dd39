"""The PointMaze ladder's oracles: the true-state read-back, the dynamics against MuJoCo, the
geodesic and discounted costs, the learned-distance table, and row (a) solving unseen mazes."""

import numpy as np
import pytest
import torch

from torchrl_jepa import MPPIPlanner, evaluate, get_task
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.models.distances import EuclideanDistance
from torchrl_jepa.models.encoders import StateEncoder
from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.maze import oracles as oracles
from torchrl_jepa.tasks.maze.env import MAX_SPEED, MazeEnv

MAZE = get_task("maze")
CELLS = maze.eval_layouts(1)[0]


@pytest.fixture(scope="module")
def env():
    e = MazeEnv(CELLS)
    yield e
    e.close()


@pytest.fixture(autouse=True)
def _one_thread(one_thread):
    """Tiny tensors: one intra-op thread (conftest)."""


def _latent(pos, vel, cells=CELLS) -> torch.Tensor:
    """Oracle latents [N, 44] of positions/velocities [N, 2] (G left at 0: not read here)."""
    pos, vel = torch.as_tensor(pos).float(), torch.as_tensor(vel).float()
    rest = torch.zeros(len(pos), 24)
    return torch.cat(
        [pos, vel, rest, torch.as_tensor(cells).reshape(1, 16).float().expand(len(pos), -1)], -1
    )


def _mujoco_rollout(env, start, velocity, actions) -> np.ndarray:
    env.reset(options={"start": start, "velocity": velocity})
    out = []
    for a in actions:
        env.move(a)
        out.append(np.concatenate([env.position, env.velocity]))
    return np.stack(out)


def test_dynamics_match_mujoco_in_free_space_and_slide_along_walls(env):
    alpha, beta = env.free_space_step()
    assert alpha == pytest.approx(0.015, abs=1e-3) and beta == pytest.approx(0.025, abs=1e-3)
    dynamics = oracles.TrueMazeDynamics(MAX_SPEED, alpha, beta)
    # a straight run in the open: the same as MuJoCo to 1e-4
    start = maze.cell_center(np.argwhere(CELLS)[0])
    truth = _mujoco_rollout(env, start, np.array([0.5, -0.5]), [np.array([0.3, 0.2])] * 3)
    z = _latent(start[None], np.array([[0.5, -0.5]]))
    for _ in range(3):
        z = dynamics(z, torch.tensor([[0.3, 0.2]]))
    assert np.allclose(z[0, :4].numpy(), truth[-1], atol=1e-4)
    # random actions (some beyond the speed disc) bump into walls: 10 open-loop rollouts of 30
    # steps stay close to MuJoCo's, and the ball never sinks into a wall beyond the tolerance
    rng = np.random.default_rng(0)
    open_cells = np.argwhere(CELLS)
    errors = []
    for trial in range(10):
        start = maze.cell_center(open_cells[trial % len(open_cells)])
        actions = rng.uniform(-MAX_SPEED, MAX_SPEED, (30, 2))
        truth = _mujoco_rollout(env, start, np.zeros(2), actions)
        z = _latent(start[None], np.zeros((1, 2)))
        ours = []
        for a in actions:
            z = dynamics(z, torch.tensor(a[None]).float())
            ours.append(z[0, :2].clone())
        ours = torch.stack(ours)
        errors.append(np.abs(ours.numpy() - truth[:, :2]).max(1))
        walls = torch.tensor(CELLS).reshape(1, 16).expand(30, -1)
        assert oracles.position_is_free(ours, walls, 0.1 - dynamics.tolerance - 1e-3).all()
    errors = np.concatenate(errors)
    assert errors.mean() < 0.03 and errors.max() < 0.2, (errors.mean(), errors.max())
    assert (errors > 0.01).any(), "the walls were hit (the test exercises the contacts)"


def test_oracle_state_and_geodesic_costs(env):
    obs, _ = env.reset(seed=5)
    z = oracles.read_maze_state(torch.from_numpy(obs["pixels"])[None], torch.zeros(1, 2))
    g = oracles.read_maze_state(torch.from_numpy(obs["goal_pixels"])[None], torch.zeros(1, 2))
    assert np.allclose(z[0, :2], env.position, atol=0.1)
    assert torch.equal(g[0, oracles.OPEN].bool(), torch.tensor(CELLS).reshape(-1))
    geo = oracles.MazeGeodesicCost()
    d = geo(z, g)
    straight = torch.linalg.vector_norm(z[:, :2] - g[:, :2], dim=-1)
    assert (d >= straight - 1e-4).all() and (d > 1.5).all()  # >= 3 cells apart on the graph
    assert geo(g, g).item() == pytest.approx(0.0, abs=1e-5)
    value = oracles.MazeDiscountedValueCost(0.98, step_length=0.1)
    far = value(z, g)
    assert 0 < far.item() < 1 / (1 - 0.98)
    assert value(g, g).item() == pytest.approx(0.0, abs=1e-4)
    expected = (1 - 0.98 ** (d / 0.1)) / (1 - 0.98)
    assert torch.allclose(far, expected)
    with pytest.raises(ValueError, match="gamma must lie in"):
        oracles.MazeDiscountedValueCost(1.0, 0.1)
    with pytest.raises(ValueError, match="step_length must be > 0"):
        oracles.MazeDiscountedValueCost(0.9, 0.0)
    with pytest.raises(ValueError, match=r"pixels must have shape \[N, 3, 64, 64\]"):
        oracles.read_maze_state(torch.zeros(1, 2, 64, 64, dtype=torch.uint8), torch.zeros(1, 2))


def _tiny_encoder() -> StateEncoder:
    torch.manual_seed(0)
    return StateEncoder.small(in_channels=3, proprio_dim=2, latent_dim=16).eval()


def test_distance_table_is_exact_on_the_grid_with_velocity_and_close_between(env):
    encoder = _tiny_encoder()

    def encode(pixels, velocity):
        with torch.no_grad():
            return encoder(pixels, velocity)

    table = oracles.LearnedMazeDistanceTable(encode, EuclideanDistance(), grid_step=0.25)
    goal = torch.tensor(maze.cell_center(np.argwhere(CELLS)[-1])).float()
    gz = _latent(goal[None], torch.zeros(1, 2))
    exact_goal = encode(torch.from_numpy(env.frame_at(goal.numpy()))[None], torch.zeros(1, 2))
    # grid points of open cells, at random velocities: exact (the velocity term is affine)
    pts = torch.tensor(maze.cell_center(np.argwhere(CELLS)[:3])).float() + 0.25
    vel = torch.randn(3, 2, generator=torch.Generator().manual_seed(1)) * 2
    frames = torch.from_numpy(np.stack([env.frame_at(p) for p in pts.numpy()]))
    exact = EuclideanDistance()(encode(frames, vel), exact_goal)
    got = table(_latent(pts, vel), gz.expand(3, -1))
    assert torch.allclose(got, exact, rtol=1e-4, atol=1e-4)
    err = table.interpolation_error(torch.tensor(CELLS), goal, num=40)
    assert err["mean_abs_error"] < 0.25 * err["mean_distance"]
    assert err["positions"] == 40
    # a distance per (state, goal) pair, one table per goal
    other = _latent(goal[None] * 0, torch.zeros(1, 2))
    assert table(_latent(pts, vel), other.expand(3, -1)).shape == (3,)

    def not_affine(pixels, velocity):
        return encode(pixels, velocity**2)

    for rtol in (oracles.FP32_AFFINE_RTOL, oracles.BF16_AFFINE_RTOL):
        bad = oracles.LearnedMazeDistanceTable(
            not_affine, EuclideanDistance(), grid_step=0.5, affine_rtol=rtol
        )
        with pytest.raises(ValueError, match="affine in the velocity.*relative error"):
            bad(_latent(pts, vel), gz.expand(3, -1))


def test_distance_table_tabulates_the_velocity_of_an_encoder_not_affine_in_it(env):
    """``velocity_step``: an encoder whose velocity goes through a nonlinearity (the spatial
    one's ResBlock; ``v**2`` here) gets a grid over position and velocity, exact on its points
    and close between; an affine encoder keeps the exact velocity term."""
    encoder = _tiny_encoder()

    def not_affine(pixels, velocity):
        with torch.no_grad():
            return encoder(pixels, velocity**2 / 4)

    table = oracles.LearnedMazeDistanceTable(
        not_affine, EuclideanDistance(), velocity_step=1.0, velocity_grid_step=0.5, max_speed=4
    )
    goal = torch.tensor(maze.cell_center(np.argwhere(CELLS)[-1])).float()
    gz = _latent(goal[None], torch.zeros(1, 2))
    exact_goal = not_affine(torch.from_numpy(env.frame_at(goal.numpy()))[None], torch.zeros(1, 2))
    pts = torch.tensor(maze.cell_center(np.argwhere(CELLS)[:3])).float() + 0.5  # grid points
    vel = torch.tensor([[1.0, -2.0], [3.0, 0.0], [-4.0, 4.0]])  # velocity grid points
    frames = torch.from_numpy(np.stack([env.frame_at(p) for p in pts.numpy()]))
    exact = EuclideanDistance()(not_affine(frames, vel), exact_goal)
    got = table(_latent(pts, vel), gz.expand(3, -1))
    assert table.velocity_mode == "grid" and len(table.velocity_coords) == 9
    torch.testing.assert_close(got, exact, rtol=1e-4, atol=1e-4)
    between = table(_latent(pts, vel + 0.5), gz.expand(3, -1))  # off the velocity grid
    assert not torch.allclose(between, got)
    err = table.interpolation_error(torch.tensor(CELLS), goal, num=40)
    assert err["velocity"] == "grid" and err["mean_abs_error"] < 0.25 * err["mean_distance"]

    def affine(pixels, velocity):
        with torch.no_grad():
            return encoder(pixels, velocity)

    kept = oracles.LearnedMazeDistanceTable(affine, EuclideanDistance(), velocity_step=1.0)
    kept(_latent(pts, vel), gz.expand(3, -1))
    assert kept.velocity_mode == "affine"
    with pytest.raises(ValueError, match="velocity_step must be > 0"):
        oracles.LearnedMazeDistanceTable(affine, EuclideanDistance(), velocity_step=0.0)


def test_distance_table_of_a_bf16_encoder_needs_the_bf16_tolerance():
    encoder = _tiny_encoder()

    def encode(pixels, velocity):  # as a run with train.bf16 encodes (AMX / AVX-512 BF16 CPUs)
        with torch.no_grad(), torch.autocast("cpu", torch.bfloat16):
            return encoder(pixels, velocity).float()

    pts, vel = torch.tensor([[-1.0, -1.0]]), torch.tensor([[0.5, -0.3]])
    goal = _latent(torch.tensor([[1.0, 1.0]]), torch.zeros(1, 2))
    strict = oracles.LearnedMazeDistanceTable(encode, EuclideanDistance(), grid_step=0.5)
    with pytest.raises(ValueError, match="a bf16 encoder needs"):
        strict(_latent(pts, vel), goal)
    table = oracles.LearnedMazeDistanceTable(
        encode, EuclideanDistance(), grid_step=0.5, affine_rtol=oracles.BF16_AFFINE_RTOL
    )
    assert torch.isfinite(table(_latent(pts, vel), goal)).all()
    with pytest.raises(ValueError, match="affine_rtol must be > 0"):
        oracles.LearnedMazeDistanceTable(encode, EuclideanDistance(), affine_rtol=0.0)


def test_row_a_true_dynamics_and_geodesic_solve_unseen_mazes(env):
    alpha, beta = env.free_space_step()
    planner_env = LatentGoalEnv(
        oracles.TrueMazeDynamics(MAX_SPEED, alpha, beta),
        oracles.MazeGeodesicCost(),
        latent_dim=oracles.STATE_DIM,
        action_dim=2,
        action_bound=MAX_SPEED,
    )
    planner = MPPIPlanner(planner_env, "maze", seed=0, num_samples=200, horizon=16)
    kw = dict(episodes=4, seed=11, episode_length=80, replan_every=4, chunk=4, progress=False)
    result = evaluate(MAZE, oracles.read_maze_state, planner, **kw)
    floor = MAZE.random_policy_success(4, 11, episode_length=80)
    assert result.metrics()["success_rate"] >= 0.75 > floor
