"""Tests of LatentGoalEnv and the MPPI planner, with oracle models of the Wall task.

Oracle latents: the "encoder" is the true position (plus the layout, carried as extra latent dims
that the oracle predictor passes through); the predictor is the true dynamics; the distance is
Euclidean, or the true shortest-path (geodesic) distance around the wall through the door.
"""

from __future__ import annotations

import math

import pytest
import torch
from oracles import (
    FreeDynamics,
    GeodesicDistance,
    PositionDistance,
    WallDynamics,
    _norm,
    wall_latents,
)
from tensordict import TensorDict
from torch import nn
from torchrl.envs.utils import check_env_specs
from torchrl.modules.planners.common import MPCPlannerBase

from torchrl_jepa.envs.latent import (
    DEFAULT_CHUNK_ROWS,
    LatentGoalEnv,
    default_chunk_size,
    project_actions,
)
from torchrl_jepa.models.distances import IQE, EuclideanDistance, SquaredDistance
from torchrl_jepa.models.predictor import Predictor
from torchrl_jepa.planners.mppi import (
    PRESETS,
    CEMPlanner,
    MPPIConfig,
    MPPIPlanner,
    colored_noise,
    get_config,
    mppi_weights,
    shift_plan,
)
from torchrl_jepa.tasks import MAZE, WALL_WB, WALL_WS  # the tasks own their presets
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.env import sample_tasks

WB = wall.PRESETS["wb"].max_norm  # 3.6 px


@pytest.fixture(autouse=True)
def _one_thread():
    """The oracle models are tiny elementwise graphs: one thread is faster (and not contended)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


# --------------------------------------------------------------------------------------------
# Oracle models
# --------------------------------------------------------------------------------------------
def closed_loop(planner, z_fn, step_fn, goal, goal_latent, steps):
    """Plan -> execute the first action -> repeat, only for unsolved episodes. Returns success [E]."""
    e = goal.shape[0]
    plan = torch.zeros(e, planner.horizon, 2)
    success = torch.zeros(e, dtype=torch.bool)
    for _ in range(steps):
        idx = (~success).nonzero().squeeze(-1)
        if idx.numel() == 0:
            break
        new = planner.plan(z_fn()[idx], goal_latent[idx], prev_plan=plan[idx], shift=1)
        plan[idx] = new
        step_fn(idx, new[:, 0])
        success |= wall.is_success(step_fn.pos, goal)
    return success


class _Stepper:
    def __init__(self, pos, fn):
        self.pos, self.fn = pos.clone(), fn

    def __call__(self, idx, action):
        self.pos[idx] = self.fn(self.pos[idx], action, idx)


def free_env(max_norm=WB, **kw):
    return LatentGoalEnv(
        FreeDynamics(max_norm), EuclideanDistance(), 2, action_bound=max_norm, **kw
    )


def small_predictor_env(latent_dim=16, distance=None, **kw):
    torch.manual_seed(0)
    pred = Predictor(latent_dim + kw.get("proprio_dim", 0), 2, hidden_dims=(32,), residual=True)
    return LatentGoalEnv(pred, distance or EuclideanDistance(), latent_dim, action_bound=1.8, **kw)


def random_problems(e, seed=0, lo=wall.FREE_LO + 2, hi=wall.FREE_HI - 2):
    g = torch.Generator().manual_seed(seed)
    return lo + torch.rand(e, 2, generator=g) * (hi - lo), lo + torch.rand(e, 2, generator=g) * (
        hi - lo
    )


# --------------------------------------------------------------------------------------------
# Presets and configuration
# --------------------------------------------------------------------------------------------
def test_presets_match_paper():
    assert set(PRESETS) == {"wall_ws", "wall_wb", "maze"}
    assert (WALL_WS.num_samples, WALL_WS.noise_sigma, WALL_WS.temperature) == (2000, 12.0, 0.005)
    assert WALL_WS.horizon == 96
    assert (WALL_WB.num_samples, WALL_WB.horizon) == (2000, 64)
    assert (MAZE.num_samples, MAZE.noise_sigma, MAZE.temperature) == (500, 5.0, 0.0025)
    assert MAZE.horizon == 100
    # noise_sigma is PLDM's variance in normalised action units -> std in env units
    assert WALL_WS.init_std == pytest.approx(math.sqrt(12) * 0.75)
    assert WALL_WB.init_std == pytest.approx(2 * WALL_WS.init_std)
    assert MAZE.init_std == pytest.approx(math.sqrt(5))
    assert get_config("wall_wb", num_samples=10).num_samples == 10
    assert get_config(noise_std=0.3).init_std == 0.3
    assert get_config("maze").std_bounds == (0.05, pytest.approx(math.sqrt(5)))


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"horizon": 0}, "horizon"),
        ({"horizon": -3}, "horizon"),
        ({"temperature": 0.0}, "temperature"),
        ({"temperature": -1.0}, "temperature"),
        ({"num_samples": 0}, "num_samples"),
        ({"iterations": 0}, "iterations"),
        ({"top_k": 0}, "top_k"),
        ({"num_samples": 8, "top_k": 9}, "top_k"),
        ({"noise_sigma": 1.0, "noise_std": 1.0}, "not both"),
        ({"noise_sigma": -1.0}, "variance"),
        ({"min_std": 1.0, "max_std": 0.5}, "max_std"),
        ({"cost": "max"}, "cost"),
        ({"discount": 0.0}, "discount"),
        ({"pad": "mirror"}, "pad"),
        ({"noise_beta": -1.0}, "noise_beta"),
        ({"noise_beta": 5.0}, "noise_beta"),
    ],
)
def test_config_errors(kw, match):
    with pytest.raises(ValueError, match=match):
        MPPIConfig(**kw)
    with pytest.raises(ValueError, match=match):  # the same through the planner's overrides
        MPPIPlanner(free_env(), **kw)


def test_unknown_preset():
    with pytest.raises(ValueError, match="wall_ws"):
        get_config("wall")


# --------------------------------------------------------------------------------------------
# LatentGoalEnv
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "distance, proprio, dtype",
    [
        (EuclideanDistance(), 0, None),
        (SquaredDistance(), 0, None),
        (IQE(2, 8), 2, None),
        (EuclideanDistance(), 0, torch.bfloat16),
    ],
)
def test_check_env_specs(distance, proprio, dtype):
    env = small_predictor_env(16, distance, proprio_dim=proprio, predictor_dtype=dtype)
    assert env.batch_size == torch.Size([]) and not env.batch_locked
    check_env_specs(env)
    td = env.rollout(4, tensordict=env.reset(TensorDict(env.state_spec.rand((3,)), [3])))
    assert td["next", "reward"].shape == (3, 4, 1)
    assert td["next", "latent"].dtype == torch.float32
    if proprio:
        assert td["next", "proprio"].shape == (3, 4, proprio)


def test_env_reset_keeps_state_and_validates():
    env = small_predictor_env(16)
    z, g = torch.randn(5, 16), torch.randn(5, 16)
    td = env.reset(TensorDict({"latent": z, "goal_latent": g}, [5]))
    assert torch.equal(td["latent"], z) and torch.equal(td["goal_latent"], g)
    assert not td["done"].any()
    with pytest.raises(ValueError, match="goal_latent must have shape"):
        env.reset(TensorDict({"latent": z, "goal_latent": torch.randn(5, 15)}, [5]))
    with pytest.raises(KeyError, match="goal_latent"):
        env.reset(TensorDict({"latent": z}, [5]))
    with pytest.raises(ValueError, match="action_bound"):
        LatentGoalEnv(FreeDynamics(), EuclideanDistance(), 2, action_bound=0.0)


@pytest.mark.parametrize("distance", [EuclideanDistance(), SquaredDistance(), IQE(2, 8)])
@pytest.mark.parametrize("dtype", [None, torch.bfloat16])
def test_imagine_matches_env_steps(distance, dtype):
    """The fused fast path and ``env.rollout`` give the same costs (= -reward)."""
    env = small_predictor_env(16, distance, predictor_dtype=dtype)
    env.distance_block_elems = 3 * 16 * 4  # generic path: blocks of 4 (+ 2) steps of 3 rows
    e, h = 4, 6
    z, g = torch.randn(e, 16), torch.randn(e, 16)
    actions = project_actions(torch.randn(e, h, 2) * 2, 1.8)
    steps = iter(range(h))

    def policy(td):
        return td.set("action", actions[:, next(steps)])

    roll = env.rollout(h, policy, tensordict=TensorDict({"latent": z, "goal_latent": g}, [e]))
    costs = env.imagine(z, actions, g, chunk_size=3)  # chunks that split the rows
    torch.testing.assert_close(costs, -roll["next", "reward"].squeeze(-1), rtol=1e-4, atol=1e-4)
    assert costs.shape == (e, h) and not costs.requires_grad


def test_env_projects_actions_onto_norm_ball():
    env = free_env(max_norm=1.8)
    td = TensorDict({"latent": torch.zeros(1, 2), "goal_latent": torch.ones(1, 2)}, [1])
    out = env.step(td.set("action", torch.tensor([[3.0, 4.0]])))
    torch.testing.assert_close(out["next", "latent"], torch.tensor([[1.08, 1.44]]))
    box = LatentGoalEnv(
        FreeDynamics(10.0), EuclideanDistance(), 2, action_bound=1.0, action_norm="inf"
    )
    torch.testing.assert_close(
        box.project_action(torch.tensor([3.0, -0.5])), torch.tensor([1.0, -0.5])
    )


# --------------------------------------------------------------------------------------------
# Planner as a TorchRL policy
# --------------------------------------------------------------------------------------------
@pytest.mark.parametrize("batch", [(), (3,), (5,), (2, 3)])
def test_planner_policy_writes_action_and_plan(batch):
    env = small_predictor_env(16)
    planner = MPPIPlanner(env, num_samples=16, horizon=5, seed=0)
    assert isinstance(planner, MPCPlannerBase)
    td = env.reset(TensorDict(env.state_spec.rand(batch), batch))
    before = td.clone()
    out = planner(td)
    assert out is td
    assert out["action"].shape == (*batch, 2) and out["plan"].shape == (*batch, 5, 2)
    assert env.action_spec.is_in(out["action"])
    torch.testing.assert_close(out["action"], out["plan"][..., 0, :])
    for key in before.keys():
        assert torch.equal(before[key], out[key])


def test_planner_with_proprio_state():
    """With proprioception the predictor state is cat(latent, proprio); the goal is latent only."""
    env = small_predictor_env(16, proprio_dim=2)
    planner = MPPIPlanner(env, num_samples=16, horizon=4, seed=0)
    td = env.reset(TensorDict(env.state_spec.rand((3,)), [3]))
    out = env.rollout(3, planner, tensordict=td)
    assert out["plan"].shape == (3, 3, 4, 2) and out["next", "proprio"].shape == (3, 3, 2)
    z = torch.cat([td["latent"], td["proprio"]], -1)
    assert planner.plan(z, td["goal_latent"]).shape == (3, 4, 2)
    with pytest.raises(ValueError, match="proprio_dim 2"):
        planner.plan(td["latent"], td["goal_latent"])


def test_env_rollout_with_planner_reaches_goal():
    env = free_env()
    planner = MPPIPlanner(env, num_samples=64, horizon=8, seed=0)
    start, goal = random_problems(4, seed=3)
    td = TensorDict({"latent": start, "goal_latent": goal}, [4])
    roll = env.rollout(30, planner, tensordict=td)
    assert roll["plan"].shape == (4, 30, 8, 2)
    assert env.action_spec.is_in(roll["action"])
    dist = -roll["next", "reward"][..., 0]
    assert (dist.amin(-1) < 1.41).all(), dist  # success: within 1.41 px at some step
    assert (dist[:, -1] < 0.2 * dist[:, 0]).all()


def test_policy_warm_start_carries_shifted_plan():
    """With negligible noise the plan only moves by the warm-start shift."""
    env = free_env()
    planner = MPPIPlanner(env, num_samples=8, horizon=6, noise_std=1e-6, min_std=0.0, seed=0)
    prev = project_actions(torch.randn(2, 6, 2), WB)
    td = TensorDict(
        {"latent": torch.zeros(2, 2), "goal_latent": torch.ones(2, 2), "plan": prev}, [2]
    )
    out = planner(td.clone())
    torch.testing.assert_close(out["plan"], shift_plan(prev, 1, 6), atol=1e-5, rtol=0)
    # a reset episode (is_init) starts from zeros instead
    td["is_init"] = torch.tensor([[True], [False]])
    out = planner(td)
    torch.testing.assert_close(out["plan"][0], torch.zeros(6, 2), atol=1e-5, rtol=0)
    torch.testing.assert_close(out["plan"][1], shift_plan(prev, 1, 6)[1], atol=1e-5, rtol=0)


# --------------------------------------------------------------------------------------------
# Warm start, bounds, NaN safety, edge cases
# --------------------------------------------------------------------------------------------
def test_shift_plan():
    prev = torch.arange(1.0, 6.0)[None, :, None].expand(2, 5, 2)  # steps 1..5
    assert shift_plan(prev, 2, 5)[0, :, 0].tolist() == [3, 4, 5, 0, 0]
    assert shift_plan(prev, 2, 5, pad="last")[0, :, 0].tolist() == [3, 4, 5, 5, 5]
    assert shift_plan(prev, 1, 2)[0, :, 0].tolist() == [2, 3]  # shorter horizon: cut
    assert shift_plan(prev, 0, 7)[0, :, 0].tolist() == [1, 2, 3, 4, 5, 0, 0]
    assert shift_plan(prev, 9, 3, pad="last")[0, :, 0].tolist() == [5, 5, 5]
    assert shift_plan(prev, 9, 3)[0, :, 0].tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="shift"):
        shift_plan(prev, -1, 3)


@pytest.mark.parametrize("shift, horizon", [(1, 6), (3, 6), (2, 4), (0, 9)])
def test_plan_warm_start_uses_shifted_previous_plan(shift, horizon):
    env = free_env()
    planner = MPPIPlanner(env, num_samples=8, horizon=6, noise_std=1e-6, min_std=0.0, seed=0)
    prev = project_actions(torch.randn(3, 6, 2) * 3, WB)
    start, goal = random_problems(3)
    plan = planner.plan(start, goal, horizon=horizon, prev_plan=prev, shift=shift)
    torch.testing.assert_close(plan, shift_plan(prev, shift, horizon), atol=1e-5, rtol=0)


@pytest.mark.parametrize("norm", ["l2", "inf"])
def test_actions_always_within_bounds(norm):
    env = LatentGoalEnv(
        FreeDynamics(100.0), EuclideanDistance(), 2, action_bound=1.8, action_norm=norm
    )
    planner = MPPIPlanner(env, num_samples=64, horizon=10, iterations=3, noise_std=50.0, seed=0)
    start, goal = random_problems(6)
    plan = planner.plan(start, goal * 100)  # far goals push to the bound
    bound = _norm(plan) if norm == "l2" else plan.abs().amax(-1)
    assert (bound <= 1.8 + 1e-5).all()
    assert bound.max() > 1.7  # the bound is actually reached
    assert env.action_spec.is_in(plan.reshape(-1, 2))


def test_large_costs_give_finite_actions():
    class Huge(nn.Module):
        def forward(self, z, g):
            return 1e6 * _norm(z - g) + 1e6

    env = LatentGoalEnv(FreeDynamics(), Huge(), 2, action_bound=WB)
    planner = MPPIPlanner(env, num_samples=32, horizon=8, iterations=2, temperature=1e-4, seed=0)
    start, goal = random_problems(4)
    plan, info = planner.plan(start, goal, return_info=True)
    assert torch.isfinite(plan).all() and torch.isfinite(info["std"]).all()
    assert info["min_cost"].min() > 1e7
    # the planner still moves towards the goal
    moved = _norm(start + plan[:, 0] - goal) < _norm(start - goal)
    assert moved.all()


def test_mppi_weights_nan_safe():
    w = mppi_weights(torch.tensor([[1e6, 1e6 + 1, math.nan, math.inf], [math.inf] * 4]), 1e-3)
    assert torch.isfinite(w).all()
    torch.testing.assert_close(w[0], torch.tensor([1.0, 0.0, 0.0, 0.0]))
    torch.testing.assert_close(w[1], torch.full((4,), 0.25))  # nothing finite: uniform
    w = mppi_weights(torch.tensor([[0.0, 0.1, 0.2, 5.0]]), 1.0, top_k=2)
    assert (w[0, 2:] == 0).all() and w[0, 0] > w[0, 1] > 0
    assert torch.isfinite(mppi_weights(torch.tensor([[-math.inf, 0.0]]), 1.0)).all()


@pytest.mark.parametrize(
    "num_samples, top_k, iterations", [(1, None, 1), (1, 1, 3), (16, 1, 3), (16, 16, 2)]
)
def test_sample_count_and_top_k_edge_cases(num_samples, top_k, iterations):
    env = free_env()
    planner = MPPIPlanner(
        env, num_samples=num_samples, top_k=top_k, horizon=4, iterations=iterations, seed=0
    )
    start, goal = random_problems(3)
    plan, info = planner.plan(start, goal, return_info=True)
    assert plan.shape == (3, 4, 2) and torch.isfinite(plan).all()
    assert (info["std"] >= planner.config.min_std).all()  # a single elite does not collapse std
    assert ((info["ess"] >= 1 - 1e-5) & (info["ess"] <= num_samples + 1e-3)).all()


@pytest.mark.parametrize("cost", ["sum", "terminal", "discounted"])
def test_cost_modes_plan_towards_goal(cost):
    env = free_env()
    planner = MPPIPlanner(env, num_samples=128, horizon=6, cost=cost, discount=0.9, seed=0)
    start, goal = random_problems(8, seed=1)
    plan = planner.plan(start, goal)
    end = start + plan.sum(1)
    assert (_norm(end - goal) < _norm(start - goal)).all()


@pytest.mark.parametrize("n", [1, 2, 7, 32])
def test_colored_noise_keeps_unit_variance_and_correlates_steps_more_with_beta(n):
    white = torch.randn(20_000, n, 2, generator=torch.Generator().manual_seed(0))
    assert colored_noise(white, 0.0) is white
    lag1 = []
    for beta in (0.0, 1.0, 2.0):
        y = colored_noise(white, beta)
        assert y.shape == white.shape and y.dtype == white.dtype
        assert torch.allclose(y.var(0), torch.ones(n, 2), atol=0.06), "unit variance per step"
        if n > 1:
            lag1.append(torch.corrcoef(torch.stack([y[:, 0, 0], y[:, 1, 0]]))[0, 1].item())
    if n >= 7:  # white: uncorrelated; pink, red: ever more correlated neighbours
        assert abs(lag1[0]) < 0.03 and lag1[0] + 0.3 < lag1[1] < lag1[2] - 0.1


def test_red_noise_gives_smoother_candidates_and_still_plans_towards_goal():
    """β = 2 candidates turn less between steps than white ones of the same std, and a
    planner sampling them still plans towards the goal."""
    white = torch.randn(4000, 16, 2, generator=torch.Generator().manual_seed(1))
    turn = {b: (colored_noise(white, b).diff(dim=1).norm(dim=-1).mean()).item() for b in (0, 2)}
    assert turn[2] < 0.5 * turn[0]
    env = free_env()
    start, goal = random_problems(8, seed=1)
    red = MPPIPlanner(env, num_samples=128, horizon=6, noise_beta=2.0, seed=0)
    plan = red.plan(start, goal)
    assert (_norm(start + plan.sum(1) - goal) < _norm(start - goal)).all()
    white_plan = MPPIPlanner(env, num_samples=128, horizon=6, seed=0).plan(start, goal)
    assert not torch.equal(plan, white_plan)
    same = MPPIPlanner(env, num_samples=128, horizon=6, noise_beta=0.0, seed=0).plan(start, goal)
    assert torch.equal(same, white_plan), "beta 0 is today's white noise, bit for bit"


def test_control_cost_option():
    env = free_env()
    start, goal = random_problems(4, seed=2)
    prev = project_actions(torch.randn(4, 6, 2), WB)
    kw = dict(num_samples=64, horizon=6, seed=0)
    with_ctrl = MPPIPlanner(env, control_cost=True, **kw).plan(start, goal, prev_plan=prev)
    without = MPPIPlanner(env, **kw).plan(start, goal, prev_plan=prev)
    assert torch.isfinite(with_ctrl).all() and not torch.equal(with_ctrl, without)


# --------------------------------------------------------------------------------------------
# Determinism and batching
# --------------------------------------------------------------------------------------------
def test_batched_equals_separate_calls():
    """E problems in one call == E consecutive single-problem calls sharing the generator."""
    env = free_env()
    start, goal = random_problems(5)
    prev = project_actions(torch.randn(5, 12, 2), WB)
    kw = dict(num_samples=40, horizon=10, iterations=2)
    batched = MPPIPlanner(env, seed=7, chunk_size=80, **kw).plan(
        start, goal, prev_plan=prev, shift=2
    )
    single = MPPIPlanner(env, seed=7, **kw)
    separate = torch.stack(
        [single.plan(start[i], goal[i], prev_plan=prev[i], shift=2) for i in range(5)]
    )
    torch.testing.assert_close(batched, separate, rtol=0, atol=1e-6)
    # the first problem of a batch gets the plan of a fresh single call with the same seed
    first = MPPIPlanner(env, seed=7, **kw).plan(start[:1], goal[:1], prev_plan=prev[:1], shift=2)
    torch.testing.assert_close(batched[:1], first, rtol=0, atol=1e-6)
    # chunking does not change the result
    unchunked = MPPIPlanner(env, seed=7, chunk_size=10**6, **kw).plan(
        start, goal, prev_plan=prev, shift=2
    )
    torch.testing.assert_close(batched, unchunked, rtol=0, atol=1e-6)


def test_rows_per_chunk_follow_the_device_unless_given():
    """The planner imagines in the env's chunks (4096 rows on a CPU, one 131072-row chunk of
    50 x 2000 candidates on CUDA) unless its config names a size; the plan is the same."""
    assert default_chunk_size("cpu") == 4096
    assert default_chunk_size(torch.device("cuda", 1)) == DEFAULT_CHUNK_ROWS["cuda"] == 131072
    assert DEFAULT_CHUNK_ROWS["cuda"] >= 50 * 2000
    env = free_env()
    assert env.chunk_size == 4096 and free_env(chunk_size=24).chunk_size == 24
    kw = dict(num_samples=40, horizon=10, seed=7)
    assert MPPIPlanner(env, **kw).chunk_rows == 4096
    assert MPPIPlanner(free_env(chunk_size=80), **kw).chunk_rows == 80
    assert MPPIPlanner(free_env(chunk_size=80), chunk_size=120, **kw).chunk_rows == 120
    start, goal = random_problems(5)
    by_env = MPPIPlanner(free_env(chunk_size=80), **kw).plan(start, goal)  # 2 problems a chunk
    torch.testing.assert_close(by_env, MPPIPlanner(env, **kw).plan(start, goal), rtol=0, atol=1e-6)
    with pytest.raises(ValueError, match="chunk_size must be a positive int"):
        MPPIPlanner(env, chunk_size=0, **kw)
    with pytest.raises(ValueError, match="chunk_size must be >= 1"):
        free_env(chunk_size=0)


def test_batched_mlp_predictor_matches_separate_calls():
    env = small_predictor_env(16)
    z, g = torch.randn(3, 16), torch.randn(3, 16)
    batched = MPPIPlanner(env, num_samples=32, horizon=5, seed=1, chunk_size=40).plan(z, g)
    single = MPPIPlanner(env, num_samples=32, horizon=5, seed=1)
    separate = torch.cat([single.plan(z[i : i + 1], g[i : i + 1]) for i in range(3)])
    torch.testing.assert_close(batched, separate, rtol=1e-4, atol=1e-4)


def test_same_seed_same_plan_and_generator_argument():
    env = free_env()
    start, goal = random_problems(4)
    a = MPPIPlanner(env, num_samples=32, horizon=6, seed=3).plan(start, goal)
    b = MPPIPlanner(env, num_samples=32, horizon=6, seed=3).plan(start, goal)
    c = MPPIPlanner(env, num_samples=32, horizon=6, seed=4).plan(start, goal)
    d = MPPIPlanner(env, num_samples=32, horizon=6, seed=0).plan(
        start, goal, generator=torch.Generator().manual_seed(3)
    )
    assert torch.equal(a, b) and torch.equal(a, d) and not torch.equal(a, c)


def test_identical_problems_in_a_batch_agree_in_distribution():
    """Copies of one problem get independent noise (different plans) but the same plan law."""
    env = free_env()
    start, goal = torch.tensor([[10.0, 10.0]]), torch.tensor([[40.0, 20.0]])
    planner = MPPIPlanner(env, num_samples=64, horizon=4, temperature=1.0, seed=0)
    batched = planner.plan(start.expand(64, 2), goal.expand(64, 2))[:, 0]
    separate = torch.cat([planner.plan(start, goal)[:, 0] for _ in range(64)])
    assert batched.std(0).min() > 0
    assert _norm(batched.mean(0) - separate.mean(0)) < 4 * batched.std(0).max() / math.sqrt(
        64
    ) * math.sqrt(2)
    direction = (goal - start) / _norm(goal - start)
    assert (batched.mean(0) @ direction[0]) > 0.25 * WB  # towards the goal


# --------------------------------------------------------------------------------------------
# Bad input
# --------------------------------------------------------------------------------------------
def test_bad_inputs_raise_clear_errors():
    env = small_predictor_env(16)
    planner = MPPIPlanner(env, num_samples=8, horizon=4, seed=0)
    z = torch.randn(2, 16)
    with pytest.raises(ValueError, match="goal latent must have shape"):
        planner.plan(z, torch.randn(2, 15))
    with pytest.raises(ValueError, match="goal_latent must have shape"):
        planner(TensorDict({"latent": z, "goal_latent": torch.randn(2, 15)}, [2]))
    with pytest.raises(ValueError, match="z must have shape"):
        planner.plan(torch.randn(2, 15), torch.randn(2, 16))
    with pytest.raises(ValueError, match="horizon"):
        planner.plan(z, torch.randn(2, 16), horizon=0)
    with pytest.raises(ValueError, match="horizon"):
        planner.plan(z, torch.randn(2, 16), horizon=-2)
    with pytest.raises(ValueError, match="prev_plan"):
        planner.plan(z, torch.randn(2, 16), prev_plan=torch.zeros(2, 4, 3))
    with pytest.raises(ValueError, match="shift"):
        planner.plan(z, torch.randn(2, 16), shift=-1)
    with pytest.raises(ValueError, match="temperature"):
        MPPIPlanner(env, temperature=0.0)
    with pytest.raises(ValueError, match="temperature"):
        MPPIPlanner(env, "wall_ws", temperature=-0.1)
    with pytest.raises(TypeError, match="imagine"):
        MPPIPlanner(object())


# --------------------------------------------------------------------------------------------
# bf16, autograd, variable horizon
# --------------------------------------------------------------------------------------------
def test_bf16_predictor_copy():
    torch.manual_seed(0)
    pred = Predictor(64, 2, hidden_dims=(128,), residual=True)
    env32 = LatentGoalEnv(pred, EuclideanDistance(), 64, action_bound=1.8)
    env16 = LatentGoalEnv(
        pred, EuclideanDistance(), 64, action_bound=1.8, predictor_dtype=torch.bfloat16
    )
    z, g = torch.randn(8, 64), torch.randn(8, 64)
    a = project_actions(torch.randn(8, 5, 2), 1.8)
    c32, c16 = env32.imagine(z, a, g), env16.imagine(z, a, g)
    assert c16.dtype == torch.float32
    torch.testing.assert_close(c16, c32, rtol=0.05, atol=0.05)
    assert pred.mlp[0].weight.dtype == torch.float32  # the original is untouched
    assert all(v.dtype == torch.float32 for v in env16.state_dict().values())
    env32.set_predictor_dtype(torch.bfloat16)  # the env owns its predictor's dtype
    assert env32.predictor_dtype == torch.bfloat16
    planner = MPPIPlanner(env32, num_samples=16, horizon=5, seed=0)
    assert torch.isfinite(planner.plan(z, g)).all()


def test_planning_builds_no_graph():
    env = small_predictor_env(16)
    planner = MPPIPlanner(env, num_samples=8, horizon=4, seed=0)
    td = planner(TensorDict({"latent": torch.randn(2, 16), "goal_latent": torch.randn(2, 16)}, [2]))
    assert not td["action"].requires_grad and not td["plan"].requires_grad
    assert all(p.grad is None for p in env.predictor.parameters())


def test_variable_horizon_and_unbatched_input():
    env = free_env()
    planner = MPPIPlanner(env, num_samples=16, horizon=8, seed=0)
    start, goal = random_problems(2)
    plan = planner.plan(start, goal)
    assert plan.shape == (2, 8, 2)
    assert planner.plan(start, goal, horizon=3, prev_plan=plan, shift=5).shape == (2, 3, 2)
    assert planner.plan(start[0], goal[0], horizon=5).shape == (5, 2)
    assert planner.plan(start, goal[0]).shape == (2, 8, 2)  # a shared goal broadcasts


# --------------------------------------------------------------------------------------------
# Oracle closed-loop planning
# --------------------------------------------------------------------------------------------
def test_fast_geodesic_oracle_matches_reference():
    gen = torch.Generator().manual_seed(0)
    layouts = wall.sample_layouts(1000, gen)
    p, q = wall.sample_free_positions(layouts, gen), wall.sample_free_positions(layouts, gen)
    zp, zq = wall_latents(p, q, layouts)
    torch.testing.assert_close(
        GeodesicDistance()(zp, zq), wall.geodesic_distance(p, q, layouts), rtol=1e-5, atol=1e-4
    )


def test_oracle_open_arena_reaches_goal():
    """True position encoder + obstacle-free dynamics + Euclidean cost: >= 95 % of 40 episodes."""
    env = free_env()
    planner = MPPIPlanner(env, "wall_wb", num_samples=200, horizon=16, seed=0)
    start, goal = random_problems(40, seed=11)

    def step(p, a, idx):
        return (p + wall.clip_action_norm(a, WB)).clamp(wall.FREE_LO, wall.FREE_HI)

    stepper = _Stepper(start, step)
    success = closed_loop(planner, lambda: stepper.pos, stepper, goal, goal, steps=48)
    print(f"open arena success: {success.float().mean():.3f}")
    assert success.float().mean() >= 0.95


def test_oracle_wall_geodesic_beats_euclidean():
    """The paper's point in numbers: a geodesic cost crosses the door, Euclidean gets stuck."""
    layouts, start, goal = sample_tasks(40, torch.Generator().manual_seed(1))
    rates = {}
    for name, dist in (("geodesic", GeodesicDistance()), ("euclidean", PositionDistance())):
        env = LatentGoalEnv(WallDynamics(), dist, 8, action_bound=WB)
        planner = MPPIPlanner(env, "wall_wb", num_samples=200, horizon=16, seed=0)
        stepper = _Stepper(start, lambda p, a, idx: wall.step_positions(p, a, layouts[idx], WB))
        _, goal_z = wall_latents(start, goal, layouts)
        success = closed_loop(
            planner,
            lambda s=stepper: wall_latents(s.pos, goal, layouts)[0],
            stepper,
            goal,
            goal_z,
            steps=wall.PRESETS["wb"].episode_length,
        )
        rates[name] = success.float().mean().item()
        if name == "euclidean":  # failures are stuck against the wall on the start side
            fail = ~success
            assert fail.any()
            pos = stepper.pos[fail]
            gap = (pos[:, 0] - layouts[fail, 0].float()).abs() - wall.WALL_THICKNESS / 2
            assert (gap < 1.0).float().mean() >= 0.8
            assert (
                wall.side_of_wall(pos, layouts[fail])
                != wall.side_of_wall(goal[fail], layouts[fail])
            ).all()
    print(f"wall success: {rates}")
    assert rates["geodesic"] >= 0.9
    assert rates["euclidean"] <= rates["geodesic"] - 0.2


# ---------------------------------------------------------------------------- CEM
def test_cem_oracle_open_arena_reaches_goal():
    """CEM on the same oracle as MPPI's test: >= 95 % of 40 episodes."""
    env = free_env()
    planner = CEMPlanner(env, "wall_wb", num_samples=200, horizon=16, iterations=3, seed=0)
    start, goal = random_problems(40, seed=11)

    def step(p, a, idx):
        return (p + wall.clip_action_norm(a, WB)).clamp(wall.FREE_LO, wall.FREE_HI)

    stepper = _Stepper(start, step)
    success = closed_loop(planner, lambda: stepper.pos, stepper, goal, goal, steps=48)
    assert success.float().mean() >= 0.95


def test_cem_oracle_wall_geodesic_crosses_the_door():
    layouts, start, goal = sample_tasks(40, torch.Generator().manual_seed(1))
    env = LatentGoalEnv(WallDynamics(), GeodesicDistance(), 8, action_bound=WB)
    planner = CEMPlanner(env, "wall_wb", num_samples=200, horizon=16, iterations=3, seed=0)
    stepper = _Stepper(start, lambda p, a, idx: wall.step_positions(p, a, layouts[idx], WB))
    _, goal_z = wall_latents(start, goal, layouts)
    success = closed_loop(
        planner,
        lambda: wall_latents(stepper.pos, goal, layouts)[0],
        stepper,
        goal,
        goal_z,
        steps=wall.PRESETS["wb"].episode_length,
    )
    assert success.float().mean() >= 0.8


def test_cem_weights_are_uniform_on_the_elites_and_the_policy_api_is_mppis():
    env = free_env()
    planner = CEMPlanner(env, num_samples=20, horizon=4, seed=0)
    assert planner.num_elites == 2  # 10 % of the samples
    costs = torch.tensor([[5.0, 1.0, float("nan"), 3.0, 0.5]])
    w = CEMPlanner(env, num_samples=5, num_elites=2, seed=0).weights(costs)
    assert torch.equal(w, torch.tensor([[0.0, 0.5, 0.0, 0.0, 0.5]]))
    td = TensorDict({"latent": torch.randn(3, 2), "goal_latent": torch.randn(3, 2)}, [3])
    out = planner(td)
    assert out["action"].shape == (3, 2) and out["plan"].shape == (3, 4, 2)
    for bad in (0, 21, 2.5, True):
        with pytest.raises(
            ValueError, match="num_elites must be an int in \\[1, num_samples = 20\\]"
        ):
            CEMPlanner(env, num_samples=20, num_elites=bad)
