"""Closed-loop MPC evaluation on the real PointMaze (MuJoCo) env: the evaluation problems, the
random-policy floor, the loop with a tiny random JEPA, and an oracle world model that reads the
state back from the pixels and plans with the true maze geodesic."""

import numpy as np
import pytest
import torch
from torch import nn

from torchrl_jepa.envs.latent import LatentGoalEnv, project_actions
from torchrl_jepa.models.distances import EuclideanDistance
from torchrl_jepa.models.encoders import StateEncoder
from torchrl_jepa.models.predictor import Predictor
from torchrl_jepa.planners.mpc import evaluate
from torchrl_jepa.planners.mppi import MPPIPlanner
from torchrl_jepa.tasks import get_task
from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.maze.env import MAX_SPEED, MazeBatchEnv
from torchrl_jepa.tasks.maze.oracles import MazeGeodesicCost as MazeGeodesic
from torchrl_jepa.tasks.maze.oracles import pixels_to_position
from torchrl_jepa.tasks.maze.oracles import read_maze_state as oracle_encode

MAZE = get_task("maze")


def maze_evaluation_problems(episodes: int, seed: int):
    p = MAZE.evaluation_problems(episodes, seed)
    return p.layouts, p.start, p.goal


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: a second thread only adds synchronisation
    yield
    torch.set_num_threads(threads)


def _cell_index(xy) -> np.ndarray:
    rc = maze.cell_of(xy)
    return rc[..., 0] * maze.GRID + rc[..., 1]


# ------------------------------------------------------------------------------ problems
def test_evaluation_problems_are_deterministic_unseen_and_far_apart():
    cells, start, goal = maze_evaluation_problems(45, seed=3)
    assert cells.shape == (45, 4, 4) and cells.dtype == torch.bool
    assert start.shape == goal.shape == (45, 2) and start.dtype == torch.float32
    again = maze_evaluation_problems(45, seed=3)
    assert all(torch.equal(a, b) for a, b in zip((cells, start, goal), again, strict=True))
    other = maze_evaluation_problems(45, seed=4)
    assert torch.equal(other[0], cells), "the layouts do not depend on the seed"
    assert not torch.equal(other[1], start) and not torch.equal(other[2], goal)
    # episode i uses evaluation layout i mod 40; none is a training layout
    train = {c.tobytes() for c in maze.train_layouts()}
    evals = maze.eval_layouts(40)
    for i in range(45):
        c = cells[i].numpy()
        assert np.array_equal(c, evals[i % 40])
        assert c.tobytes() not in train
    assert len({c.numpy().tobytes() for c in cells}) == 40
    # start and goal are free (with the ball's radius) and >= 3 cells apart on the cell graph
    for i in range(45):
        c = cells[i].numpy()
        s, g = start[i].double().numpy(), goal[i].double().numpy()
        assert maze.is_free(s, c, maze.AGENT_RADIUS) and maze.is_free(g, c, maze.AGENT_RADIUS)
        assert maze.cell_distances(c)[_cell_index(s), _cell_index(g)] >= maze.MIN_CELL_DISTANCE
    # the prefix property: problem i depends only on (seed, i)
    short = maze_evaluation_problems(5, seed=3)
    assert torch.equal(short[1], start[:5]) and torch.equal(short[2], goal[:5])


def test_random_policy_floor_is_a_deterministic_rate():
    a = MAZE.random_policy_success(6, 3, episode_length=40)
    assert 0.0 <= a <= 1.0 and a * 6 == pytest.approx(round(a * 6))
    assert a == MAZE.random_policy_success(6, 3, episode_length=40)
    # a start >= 3 cells from the goal cannot be solved in 2 steps (0.4 cells at most)
    assert MAZE.random_policy_success(6, 3, episode_length=2) == 0.0


# ------------------------------------------------------------------------------ tiny JEPA
def _tiny_jepa():
    torch.manual_seed(0)
    encoder = StateEncoder(in_channels=3, widths=(8, 16, 16, 16), latent_dim=32, proprio_dim=2)
    predictor = Predictor(latent_dim=32, action_dim=2, hidden_dims=(32,))
    encoder.eval(), predictor.eval()
    env = LatentGoalEnv(
        predictor, EuclideanDistance(), latent_dim=32, action_dim=2, action_bound=MAX_SPEED
    )
    planner = MPPIPlanner(env, "maze", seed=0, num_samples=16, horizon=4)
    return encoder, planner


def test_evaluate_maze_runs_a_tiny_random_model_end_to_end():
    encoder, planner = _tiny_jepa()
    calls = []

    def encode(pixels, velocity):
        calls.append((pixels.clone(), velocity.clone()))
        return encoder(pixels, velocity)

    episodes, steps, k = 3, 12, 4
    result = evaluate(
        MAZE,
        encode,
        planner,
        episodes=episodes,
        seed=7,
        replan_every=k,
        episode_length=steps,
        chunk=2,  # two chunks: 2 + 1 episodes
        progress=False,
    )
    cells, start, goal = maze_evaluation_problems(episodes, seed=7)
    assert result.success.shape == (episodes,) and result.success.dtype == torch.bool
    assert result.steps_to_success.shape == (episodes,)
    assert result.final_distance.shape == (episodes,)
    assert result.positions.shape == (episodes, steps + 1, 2)
    assert result.layouts.shape == (episodes, 4, 4) and result.layouts.dtype == torch.bool
    assert torch.equal(result.layouts, cells) and torch.equal(result.goals, goal)
    assert torch.allclose(result.positions[:, 0], start, atol=1e-6), "episodes start at start"
    for i in range(episodes):
        assert maze.is_free(result.positions[i].double().numpy(), cells[i].numpy()).all()
    moved = torch.linalg.vector_norm(result.positions[:, -1] - result.positions[:, 0], dim=-1)
    assert (moved > 0).any(), "the planned actions were executed"
    final = torch.linalg.vector_norm(result.positions[:, -1] - goal, dim=-1)
    assert torch.allclose(result.final_distance, final, atol=1e-5)
    assert (result.steps_to_success[~result.success] == -1).all()
    m = result.metrics()
    assert set(m) == {
        "success_rate",
        "success_ci95_low",
        "success_ci95_high",
        "episodes",
        "mean_final_distance",
        "mean_steps_to_success",
        "plan_seconds_per_step",
        "planner_calls",
    }
    assert m["episodes"] == episodes and 0.0 <= m["success_rate"] <= 1.0
    assert m["success_ci95_low"] <= m["success_rate"] <= m["success_ci95_high"]
    assert m["planner_calls"] == result.planner_calls > 0 and m["plan_seconds_per_step"] > 0
    # encode sees the frames with the velocity: per chunk one goal call (zero velocity), then
    # one call per replan on the current observation
    shapes = [(tuple(p.shape), tuple(v.shape)) for p, v in calls]
    assert set(shapes) <= {((2, 3, 64, 64), (2, 2)), ((1, 3, 64, 64), (1, 2))}
    assert all(p.dtype == torch.uint8 and v.dtype == torch.float32 for p, v in calls)
    goal_calls = [v for p, v in calls if (v == 0).all()]
    assert len(goal_calls) >= 2
    # the chunk's first call encodes the goal frames, its second the start frames
    assert np.allclose(pixels_to_position(calls[0][0]), goal[:2].numpy(), atol=0.1)
    assert np.allclose(pixels_to_position(calls[1][0]), start[:2].numpy(), atol=0.1)
    assert any((v != 0).any() for _, v in calls), "current velocities are passed, not zeros"
    if not result.success.any():
        assert result.planner_calls == 2 * (steps // k) and len(calls) == 2 * (1 + steps // k)


def test_evaluate_maze_is_deterministic_and_validates():
    kw = dict(episodes=2, seed=5, replan_every=3, episode_length=6, progress=False)
    runs = []
    for _ in range(2):
        encoder, planner = _tiny_jepa()
        runs.append(evaluate(MAZE, lambda p, v, e=encoder: e(p, v), planner, **kw))
    assert torch.equal(runs[0].positions, runs[1].positions)
    encoder, planner = _tiny_jepa()
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        evaluate(MAZE, encoder, planner, episodes=0, progress=False)
    with pytest.raises(ValueError, match="replan_every must be >= 1"):
        evaluate(MAZE, encoder, planner, episodes=2, replan_every=0, progress=False)


# ------------------------------------------------------------------------------ oracle
# The oracle latent of an observation, (x, y, vx, vy, G[24], open[16]), and the maze geodesic
# are the ladder's (torchrl_jepa.tasks.maze.oracles). The distance d(z, g) is the geodesic from
# z's position to g's: straight inside the goal cell, else via the best portal of z's cell. It is
# continuous and has no local minimum but the goal, so a free-space predictor with MPPI is
# enough to solve the maze.
DT_V, DT_A = 0.015, 0.025  # free-space displacement per step: 0.015 v + 0.025 a (from data)


class FreeSpaceDynamics(nn.Module):
    """The ball's free-space dynamics (walls ignored): the velocity becomes the target."""

    def forward(self, z, a):
        a = project_actions(a, MAX_SPEED)
        pos = z[..., :2] + DT_V * z[..., 2:4] + DT_A * a
        return torch.cat([pos, a, z[..., 4:]], -1)


def test_oracle_encoder_reads_the_state_back():
    cells, start, goal = maze_evaluation_problems(5, seed=11)
    env = MazeBatchEnv(list(cells.numpy()))
    td = env.reset_to(start, goal)
    env.close()
    z = oracle_encode(td["pixels"], td["velocity"])
    assert torch.allclose(z[:, :2], start, atol=0.1)
    assert torch.equal(z[:, 28:].bool(), cells.reshape(-1, 16))
    zg = oracle_encode(td["goal_pixels"], torch.zeros(5, 2))
    assert torch.allclose(zg[:, :2], goal, atol=0.1)
    d = MazeGeodesic()(z, zg)
    straight = torch.linalg.vector_norm(start - goal, dim=-1)
    assert (d >= straight - 0.2).all() and (d >= 2.0).all(), "at least 3 cells apart"
    assert (d < 20).all(), "every goal is reachable"
    assert torch.allclose(MazeGeodesic()(zg, zg), torch.zeros(5), atol=1e-5)


class PositionDistance(nn.Module):
    """Straight-line distance between the positions (blind to the walls)."""

    def forward(self, z, g):
        return torch.linalg.vector_norm(z[..., :2] - g[..., :2], dim=-1)


def _oracle_planner(distance, seed=0):
    env = LatentGoalEnv(
        FreeSpaceDynamics(), distance, latent_dim=44, action_dim=2, action_bound=MAX_SPEED
    )
    return MPPIPlanner(env, "maze", seed=seed, num_samples=200, horizon=16)


def test_geodesic_oracle_solves_unseen_mazes_and_euclidean_gets_trapped():
    """Problem 0 of seed 11 starts in the top-left cell with the goal in the bottom-right one; the
    cell diagonally towards the goal is a dead end where the straight-line distance has a local
    minimum (the Euclidean planner ends there, ~2.3 cells away, for every planner seed tried)."""
    kw = dict(episodes=4, seed=11, episode_length=80, replan_every=4, chunk=4, progress=False)
    geo = evaluate(MAZE, oracle_encode, _oracle_planner(MazeGeodesic()), **kw)
    euc = evaluate(MAZE, oracle_encode, _oracle_planner(PositionDistance()), **kw)
    g, e = geo.metrics(), euc.metrics()
    floor = MAZE.random_policy_success(4, 11, episode_length=80)
    print(
        f"MPC oracle on 4 unseen mazes: geodesic {g['success_rate']:.2f} "
        f"(mean steps {g['mean_steps_to_success']}), euclidean {e['success_rate']:.2f}, "
        f"random {floor:.2f}"
    )
    assert g["success_rate"] >= 0.75 and bool(geo.success[0])
    assert g["success_rate"] > floor and g["success_rate"] > e["success_rate"]
    assert not euc.success[0] and euc.final_distance[0] > 1.5
    assert (geo.final_distance[geo.success] < 0.5).all()
    assert (geo.steps_to_success[geo.success] >= 1).all()
    i = int(geo.success.nonzero()[0])  # after success the ball stays put
    k = int(geo.steps_to_success[i])
    rest = geo.positions[i, k:]
    assert torch.equal(rest, rest[:1].expand_as(rest))
    for res in (geo, euc):  # the real simulator ran the episodes: never inside a wall
        for j in range(4):
            assert maze.is_free(res.positions[j].double().numpy(), res.layouts[j].numpy()).all()
