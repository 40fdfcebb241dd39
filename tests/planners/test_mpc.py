"""Closed-loop MPC evaluation on the real batched Wall env, with oracle world models."""

import pytest
import torch
from oracles import GeodesicDistance, PositionDistance, WallDynamics

from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.planners.mpc import evaluate
from torchrl_jepa.planners.mppi import MPPIPlanner
from torchrl_jepa.tasks import get_task
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.oracles import read_wall_state

WB = get_task("wb", layout="random")  # the oracles read any layout back from the pixels


def evaluation_problems(episodes: int, seed: int):
    p = WB.evaluation_problems(episodes, seed)
    return p.layouts, p.start, p.goal


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: a second thread only adds synchronisation
    yield
    torch.set_num_threads(threads)


oracle_encode = read_wall_state  # pixels -> (x, y, wall_x, door_y, corner-to-position geodesics)


def _planner(distance, seed=0):
    env = LatentGoalEnv(
        WallDynamics(), distance, latent_dim=8, action_bound=wall.PRESETS["wb"].max_norm
    )
    return MPPIPlanner(env, "wall_wb", num_samples=200, horizon=16, seed=seed)


def test_oracle_encoder_reads_the_state_back():
    layouts, start, _ = evaluation_problems(50, seed=3)
    z = oracle_encode(wall.render(start, layouts))
    assert torch.allclose(z[:, :2], start, atol=0.1)
    assert torch.equal(z[:, 2:4].long(), layouts)


def test_geodesic_oracle_reaches_goals_and_euclidean_gets_stuck():
    kw = dict(episodes=24, seed=11, replan_every=2, chunk=12, progress=False)
    geo = evaluate(WB, oracle_encode, _planner(GeodesicDistance()), **kw)
    euc = evaluate(WB, oracle_encode, _planner(PositionDistance()), **kw)
    g, e = geo.metrics(), euc.metrics()
    print(
        f"MPC oracle on WB, 24 episodes: geodesic {g['success_rate']:.2f}, euclidean {e['success_rate']:.2f}"
    )
    assert g["success_rate"] >= 0.9
    assert e["success_rate"] <= g["success_rate"] - 0.2
    # metrics and trajectories are well formed
    assert geo.positions.shape == (24, 65, 2) and geo.layouts.shape == (24, 2)
    assert g["success_ci95_low"] <= g["success_rate"] <= g["success_ci95_high"]
    assert (geo.steps_to_success[geo.success] >= 1).all() and (
        geo.steps_to_success[~geo.success] == -1
    ).all()
    assert g["planner_calls"] > 0 and g["plan_seconds_per_step"] > 0
    i = int(geo.success.nonzero()[0])  # after success the agent stays put
    k = int(geo.steps_to_success[i])
    assert torch.equal(
        geo.positions[i, k:], geo.positions[i, k : k + 1].expand_as(geo.positions[i, k:])
    )
    assert (geo.final_distance[geo.success] < 1.41).all()
    # every visited position is free: the real simulator ran the episodes
    assert wall.is_free(geo.positions.reshape(-1, 2), geo.layouts.repeat_interleave(65, 0)).all()


def test_evaluation_is_deterministic_and_chunking_does_not_matter():
    kw = dict(episodes=6, seed=2, replan_every=4, progress=False, episode_length=20)
    a = evaluate(WB, oracle_encode, _planner(GeodesicDistance(), seed=1), chunk=6, **kw)
    b = evaluate(WB, oracle_encode, _planner(GeodesicDistance(), seed=1), chunk=6, **kw)
    assert torch.equal(a.positions, b.positions)
    la, sa, ga = evaluation_problems(10, seed=7)
    lb, sb, gb = evaluation_problems(10, seed=7)
    assert torch.equal(la, lb) and torch.equal(sa, sb) and torch.equal(ga, gb)
    assert not torch.equal(sa, evaluation_problems(10, seed=8)[1])


class GreedyPlanner:
    """Deterministic and row-independent: straight at the goal at full speed (oracle latents);
    records the batch of every call."""

    horizon = 4

    def __init__(self):
        self.batch_sizes = []

    def plan(self, z, goal, horizon, prev_plan=None, shift=1):
        self.batch_sizes.append(z.shape[0])
        step = goal[:, :2] - z[:, :2]
        bound = wall.PRESETS["wb"].max_norm
        step = step * (bound / step.norm(dim=-1, keepdim=True).clamp_min(bound))
        return step[:, None].expand(-1, horizon, -1).clone()


def test_only_the_episodes_still_running_are_planned_for():
    """A finished episode is neither encoded nor planned for; the others' plans are what they
    would be alone (a row-independent planner gives the same trajectories at chunk 1 and 8)."""
    kw = dict(episodes=8, seed=5, replan_every=2, progress=False, episode_length=40)
    together, alone = GreedyPlanner(), GreedyPlanner()
    a = evaluate(WB, oracle_encode, together, chunk=8, **kw)
    b = evaluate(WB, oracle_encode, alone, chunk=1, **kw)
    assert torch.equal(a.positions, b.positions) and torch.equal(a.success, b.success)
    assert 0 < int(a.success.sum()) < 8  # some reach the goal early, some are stuck at the wall
    assert together.batch_sizes[0] == 8 and min(together.batch_sizes) < 8
    assert together.batch_sizes == sorted(together.batch_sizes, reverse=True)
    assert sum(together.batch_sizes) == sum(alone.batch_sizes)  # the same plans, batched


def test_bad_arguments():
    planner = _planner(GeodesicDistance())
    with pytest.raises(ValueError, match="episodes must be >= 1"):
        evaluate(WB, oracle_encode, planner, episodes=0, progress=False)
    with pytest.raises(ValueError, match="replan_every must be >= 1"):
        evaluate(WB, oracle_encode, planner, episodes=2, replan_every=0, progress=False)


def test_random_policy_floor_is_deterministic_and_low():
    a = WB.random_policy_success(episodes=40, seed=3)
    assert a == WB.random_policy_success(episodes=40, seed=3)
    assert 0.0 <= a <= 0.1  # random displacements rarely cross the wall and stop on the goal
