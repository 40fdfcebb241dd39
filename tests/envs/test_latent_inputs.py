"""LatentGoalEnv rejects non-finite latents where they enter: reset, step, rollout, imagine."""

from __future__ import annotations

import re

import pytest
import torch
from tensordict import TensorDict
from torch import nn

from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.models.distances import EuclideanDistance
from torchrl_jepa.models.predictor import Predictor

D = 8
GOAL = re.escape('goal latent "goal_latent" is not finite in batch rows [3, 7] (NaN or inf)')
STATE = re.escape('current latent "latent" is not finite in batch rows [3, 7] (NaN or inf)')


def make_env(proprio_dim: int = 0, predictor: nn.Module | None = None) -> LatentGoalEnv:
    torch.manual_seed(0)
    pred = predictor or Predictor(D + proprio_dim, 2, hidden_dims=(16,), residual=True)
    return LatentGoalEnv(pred, EuclideanDistance(), D, action_bound=1.8, proprio_dim=proprio_dim)


def make_td(which: str = "goal", e: int = 10, value: float = float("nan")) -> TensorDict:
    td = TensorDict({"latent": torch.randn(e, D), "goal_latent": torch.randn(e, D)}, [e])
    key = "goal_latent" if which == "goal" else "latent"
    td[key][[3, 7], 0] = value
    return td


@pytest.mark.parametrize("which, match", [("goal", GOAL), ("state", STATE)])
def test_reset_rejects_nonfinite(which, match):
    with pytest.raises(ValueError, match=match):
        make_env().reset(make_td(which))


@pytest.mark.parametrize("which, match", [("goal", GOAL), ("state", STATE)])
def test_step_rejects_nonfinite(which, match):
    td = make_td(which).set("action", torch.zeros(10, 2))
    with pytest.raises(ValueError, match=match):
        make_env().step(td)


@pytest.mark.parametrize("which, match", [("goal", GOAL), ("state", STATE)])
@pytest.mark.parametrize("value", [float("nan"), float("inf")])
def test_rollout_rejects_nonfinite_instead_of_nan_rewards(which, match, value):
    with pytest.raises(ValueError, match=match):
        make_env().rollout(3, tensordict=make_td(which, value=value), auto_reset=True)


def test_rollout_stops_at_a_nan_predicted_latent():
    class NaNAfterOne(nn.Module):
        def forward(self, z, a):
            return torch.full_like(z, float("nan"))

    env = make_env(predictor=NaNAfterOne())
    td = env.reset(make_td().set("goal_latent", torch.randn(10, D)))
    with pytest.raises(ValueError, match=re.escape('"latent" is not finite in batch rows [0, 1')):
        env.rollout(3, tensordict=td, auto_reset=False)  # step 2 reads step 1's NaN latent


def test_nonfinite_proprio_is_named():
    env = make_env(proprio_dim=2)
    td = make_td().set("goal_latent", torch.randn(10, D))
    td["proprio"] = torch.zeros(10, 2)
    td["proprio"][4, 1] = float("nan")
    match = re.escape('proprioception "proprio" is not finite in batch rows [4]')
    with pytest.raises(ValueError, match=match):
        env.reset(td)


@pytest.mark.parametrize("which", ["goal", "state"])
def test_imagine_rejects_nonfinite(which):
    env = make_env()
    td = make_td(which)
    z0, goal = td["latent"], td["goal_latent"]
    actions = torch.zeros(10, 4, 2)
    name = 'goal latent "goal_latent"' if which == "goal" else 'start latent "latent" (z0)'
    with pytest.raises(ValueError, match=re.escape(f"{name} is not finite in batch rows [3, 7]")):
        env.imagine(z0, actions, goal)
    costs = env.imagine(z0, actions, goal, check_inputs=False)  # the planner's unchecked path
    assert costs.shape == (10, 4) and not torch.isfinite(costs).all()


def test_finite_inputs_still_roll_out():
    env = make_env()
    td = TensorDict({"latent": torch.randn(5, D), "goal_latent": torch.randn(5, D)}, [5])
    out = env.rollout(3, tensordict=env.reset(td), auto_reset=False)
    assert out["next", "reward"].shape == (5, 3, 1) and torch.isfinite(out["next", "reward"]).all()
