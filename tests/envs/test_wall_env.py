"""The gymnasium Wall env, its TorchRL wrapping, and the batched TorchRL env."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from torchrl.envs import GymEnv, GymWrapper
from torchrl.envs.utils import check_env_specs

import torchrl_jepa.envs  # noqa: F401  (registers torchrl_jepa/Wall-v0)
from torchrl_jepa.tasks.wall import WALL_ENV_ID, WallBatchEnv, WallEnv, wall_info_reader
from torchrl_jepa.tasks.wall import sim as wall


@pytest.mark.parametrize("preset", ["ws", "wb"])
def test_gym_make_spaces_and_reset(preset):
    env = gym.make(WALL_ENV_ID, preset=preset)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"pixels", "goal_pixels"}
    for key in obs:
        assert obs[key].shape == (2, 64, 64) and obs[key].dtype == np.uint8
        assert env.observation_space[key].contains(obs[key])
    assert env.action_space.high[0] == pytest.approx(wall.PRESETS[preset].max_norm)
    layout = torch.as_tensor(info["layout"])[None]
    start, goal = (
        torch.as_tensor(info["position"])[None],
        torch.as_tensor(info["goal_position"])[None],
    )
    assert wall.side_of_wall(start, layout) != wall.side_of_wall(goal, layout)
    assert not info["is_success"]
    # the goal image is the render of the agent at the goal
    assert np.array_equal(obs["goal_pixels"], wall.render(goal, layout)[0].numpy())


def test_reset_is_seeded_and_layouts_vary():
    env = WallEnv("ws")
    a = env.reset(seed=5)[1]
    b = env.reset(seed=5)[1]
    assert np.array_equal(a["position"], b["position"]) and np.array_equal(a["layout"], b["layout"])
    layouts = {tuple(env.reset(seed=s)[1]["layout"]) for s in range(20)}
    assert len(layouts) > 10


def test_random_policy_episode_ends_at_time_limit():
    env = gym.make(WALL_ENV_ID, preset="wb")
    env.reset(seed=0)
    env.action_space.seed(0)
    steps = 0
    terminated = truncated = False
    while not (terminated or truncated) and steps < 1000:
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        steps += 1
    assert truncated and not terminated and steps == 64


def test_success_when_agent_is_put_on_the_goal():
    env = WallEnv("ws")
    _, info = env.reset(seed=1)
    goal = info["goal_position"]
    env.set_position(goal + np.array([0.5, 0.0], dtype=np.float32))
    _, reward, terminated, truncated, info = env.step(np.zeros(2, dtype=np.float32))
    assert info["is_success"] and terminated and not truncated and reward == 1.0


def test_gym_bad_input():
    env = WallEnv("ws")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \[2\], got \[3\]"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    with pytest.raises(ValueError, match="unknown Wall preset"):
        WallEnv("big")
    with pytest.raises(ValueError, match="inside a wall"):
        env.set_position(np.array([0.0, 0.0]))


def test_torchrl_gym_env_passes_check_env_specs_with_info():
    env = GymEnv(WALL_ENV_ID, preset="ws")
    env.set_info_dict_reader(wall_info_reader())
    check_env_specs(env, seed=0)
    rollout = env.rollout(5)
    assert rollout["next", "position"].shape == (5, 2)
    assert rollout["next", "pixels"].dtype == torch.uint8


def test_torchrl_gym_wrapper_random_rollout_ends_at_time_limit():
    env = GymWrapper(WallEnv("wb"))
    check_env_specs(env, seed=0)
    rollout = env.rollout(500)
    assert rollout.shape == (64,) and rollout["next", "truncated"][-1].item()


def test_batch_env_specs_rollout_and_consistency_with_simulator():
    env = WallBatchEnv(6, preset="wb", seed=0)
    check_env_specs(env)
    td = env.reset()
    assert td["pixels"].shape == (6, 2, 64, 64)
    actions = torch.randn(6, 2) * 3
    out = env.step(td.set("action", actions))["next"]
    expected = wall.step_positions(td["position"], actions, td["layout"], 3.6)
    assert torch.equal(out["position"], expected)
    assert torch.equal(out["pixels"], wall.render(expected, td["layout"]))
    rollout = env.rollout(200, break_when_any_done=False)
    assert rollout.shape == (6, 200)


def test_batch_env_is_seeded_and_resets_partially():
    a = WallBatchEnv(4, seed=3).reset()
    b = WallBatchEnv(4, seed=3).reset()
    c = WallBatchEnv(4, seed=4).reset()
    assert torch.equal(a["position"], b["position"]) and not torch.equal(
        a["position"], c["position"]
    )
    env = WallBatchEnv(4, seed=3)
    first = env.reset()
    mask = torch.tensor([True, False, False, True])[:, None]
    second = env.reset(first.clone().set("_reset", mask))
    assert torch.equal(second["position"][1:3], first["position"][1:3])
    assert not torch.equal(second["position"][0], first["position"][0])


def test_batch_env_success_and_time_limit():
    env = WallBatchEnv(2, preset="wb", episode_length=3, seed=0)
    layouts = torch.tensor([[30, 20], [30, 20]])
    goal = torch.tensor([[40.0, 30.0], [40.0, 30.0]])
    start = torch.tensor([[40.5, 30.0], [10.0, 30.0]])  # agent 0 starts within reach of its goal
    td = env.reset_to(layouts, start, goal)
    td = env.step(td.set("action", torch.zeros(2, 2)))["next"]
    assert (
        td["is_success"][0].item() and td["terminated"][0].item() and td["reward"][0].item() == 1.0
    )
    assert not td["done"][1].item()
    for _ in range(2):
        td = env.step(td.set("action", torch.zeros(2, 2)))["next"]
    assert td["truncated"][1].item() and td["done"][1].item() and not td["terminated"][1].item()
    with pytest.raises(ValueError, match="start position must be free"):
        env.reset_to(layouts, torch.tensor([[30.0, 40.0], [10.0, 30.0]]), goal)
