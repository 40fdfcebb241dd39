"""MPPIPlanner rejects non-finite current / goal latents with a message naming key and rows."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict

import torchrl_jepa.envs.latent as latent_mod
import torchrl_jepa.planners.mppi as mppi_mod
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.models.distances import EuclideanDistance
from torchrl_jepa.models.predictor import Predictor
from torchrl_jepa.planners.mppi import MPPIPlanner

D = 8
GOAL = re.escape('goal latent "goal_latent" is not finite in batch rows [3, 7] (NaN or inf)')
STATE = re.escape('current latent "latent" is not finite in batch rows [3, 7] (NaN or inf)')


def make_planner(proprio_dim: int = 0, **kw) -> MPPIPlanner:
    torch.manual_seed(0)
    pred = Predictor(D + proprio_dim, 2, hidden_dims=(16,), residual=True)
    env = LatentGoalEnv(pred, EuclideanDistance(), D, action_bound=1.8, proprio_dim=proprio_dim)
    kw = {"num_samples": 8, "horizon": 4, "iterations": 2, **kw}
    return MPPIPlanner(env, seed=0, **kw)


def problems(e: int = 10, bad=(3, 7), which: str = "goal", value: float = float("nan")):
    z, goal = torch.randn(e, D), torch.randn(e, D)
    target = goal if which == "goal" else z
    target[list(bad), 1] = value
    return z, goal


@pytest.mark.parametrize("value", [float("nan"), float("inf"), -float("inf")])
def test_plan_rejects_nonfinite_goal(value):
    planner = make_planner()
    z, goal = problems(value=value)
    with pytest.raises(ValueError, match=GOAL):
        planner.plan(z, goal)


def test_plan_rejects_nonfinite_state_as_the_mpc_loop_calls_it():
    planner = make_planner()
    z, goal = problems(which="state")
    plan = torch.zeros(10, 4, 2)
    with pytest.raises(ValueError, match=STATE):
        planner.plan(z, goal, horizon=3, prev_plan=plan, shift=1)


def test_plan_shared_goal_and_unbatched_state():
    planner = make_planner()
    goal = torch.full((D,), float("nan"))
    with pytest.raises(ValueError, match=r'goal latent "goal_latent" is not finite \(NaN or inf\)'):
        planner.plan(torch.randn(5, D), goal)  # [D]: shared by all rows, no rows to name
    z = torch.randn(D)
    z[0] = float("nan")
    with pytest.raises(ValueError, match=re.escape('"latent" is not finite in batch rows [0]')):
        planner.plan(z, torch.randn(D))


def test_plan_lists_at_most_ten_rows():
    planner = make_planner()
    z, goal = problems(e=50, bad=range(0, 50, 2))
    rows = ", ".join(str(i) for i in range(0, 20, 2))
    with pytest.raises(ValueError, match=re.escape(f"batch rows [{rows}, ... +15 more]")):
        planner.plan(z, goal)


def test_plan_names_proprio_in_the_state():
    planner = make_planner(proprio_dim=2)
    z = torch.randn(4, D + 2)
    z[2, D] = float("nan")  # a proprio entry
    name = re.escape('current state "latent" + "proprio" is not finite in batch rows [2]')
    with pytest.raises(ValueError, match=name):
        planner.plan(z, torch.randn(4, D))


def test_policy_call_rejects_nonfinite_td():
    planner = make_planner()
    z, goal = problems()
    with pytest.raises(ValueError, match=GOAL):
        planner(TensorDict({"latent": z, "goal_latent": goal}, [10]))
    z, goal = problems(which="state")
    with pytest.raises(ValueError, match=STATE):
        planner(TensorDict({"latent": z, "goal_latent": goal}, [10]))
    z, goal = problems()
    td = TensorDict({"latent": z.view(2, 5, D), "goal_latent": goal.view(2, 5, D)}, [2, 5])
    with pytest.raises(ValueError, match=re.escape("batch rows [(0, 3), (1, 2)]")):
        planner(td)  # several batch dims: rows are index tuples


def test_checks_only_the_inputs_not_the_imagined_steps(monkeypatch):
    """One finiteness check per input per plan() call, none inside the MPPI loop."""
    calls = []

    def counting(x, what, hint=""):
        calls.append(what)

    monkeypatch.setattr(mppi_mod, "check_finite", counting)
    monkeypatch.setattr(latent_mod, "check_finite", counting)
    planner = make_planner(iterations=3, chunk_size=16)  # 2 chunks of problems
    z, goal = torch.randn(4, D), torch.randn(4, D)
    plan = planner.plan(z, goal)
    assert plan.shape == (4, 4, 2)
    assert calls == ['current latent "latent"', 'goal latent "goal_latent"']


def test_finite_inputs_still_plan():
    planner = make_planner()
    plan = planner.plan(torch.randn(6, D), torch.randn(6, D))
    assert plan.shape == (6, 4, 2) and torch.isfinite(plan).all()


def test_huge_finite_latents_are_not_rejected():
    """The fast path's sum overflows to inf here; the exact check must still accept them."""
    planner = make_planner()
    z = torch.full((4, D), 3e38)
    assert not torch.isfinite(z.sum())
    assert planner.plan(z, torch.full((D,), 3e38)).shape == (4, 4, 2)


def test_integer_latents_are_refused_and_float64_ones_plan_as_float32():
    planner = make_planner()
    z, goal = torch.randn(3, D), torch.randn(3, D)
    with pytest.raises(
        TypeError, match="goal latent .* must be a floating-point tensor, got torch.int64"
    ):
        planner.plan(z, goal.long())
    with pytest.raises(TypeError, match="current latent .* must be a floating-point tensor"):
        planner.plan(z.long(), goal)
    td = TensorDict({"latent": z.long(), "goal_latent": goal}, [3])
    with pytest.raises(TypeError, match="latent must be a floating-point tensor, got torch.int64"):
        planner(td)
    plan64 = make_planner().plan(z.double(), goal.double())
    torch.testing.assert_close(plan64, make_planner().plan(z, goal))
    assert plan64.dtype == torch.float32


class WrongSize(torch.nn.Module):
    def forward(self, z, a):
        return z[..., :-1]


def test_a_predictor_of_the_wrong_output_size_is_named():
    env = LatentGoalEnv(WrongSize(), EuclideanDistance(), D, action_bound=1.8)
    planner = MPPIPlanner(env, seed=0, num_samples=8, horizon=4)
    with pytest.raises(
        ValueError,
        match=r"the predictor WrongSize\(state \[1, 8\], action\) must return the state.s shape \[1, 8\].*got \[1, 7\]",
    ):
        planner.plan(torch.randn(2, D), torch.randn(2, D))
