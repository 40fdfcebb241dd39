"""Example 3: the MPPI planner as a TorchRL policy inside ``env.rollout`` on a real env.

A gymnasium point-mass env (position in [-1, 1]^2, velocity actions of norm <= 0.1) is wrapped by
TorchRL; a ``TensorDictModule`` encodes its observation into ``latent`` and the goal into
``goal_latent``, and ``MPPIPlanner`` over a ``LatentGoalEnv`` (here the true dynamics as the
predictor, and the identity as the encoder, to keep the example small: put your trained encoder
and predictor there) writes the action. ``InitTracker`` lets reset rows start a fresh plan::

    python examples/planner_policy_rollout.py
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.envs import GymWrapper, InitTracker, TransformedEnv

from torchrl_jepa import EuclideanDistance, LatentGoalEnv, MPPIPlanner

SPEED = 0.1


class PointEnv(gym.Env):
    """Reach ``goal`` from a random start; success within 0.05."""

    def __init__(self, episode_length: int = 60):
        box = gym.spaces.Box(-1.0, 1.0, (2,), np.float32)
        self.observation_space = gym.spaces.Dict(observation=box, goal=box)
        self.action_space = gym.spaces.Box(-SPEED, SPEED, (2,), np.float32)
        self.episode_length = episode_length

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos, self.goal = (
            self.np_random.uniform(-0.9, 0.9, 2).astype(np.float32) for _ in "ab"
        )
        self.t = 0
        return {"observation": self.pos.copy(), "goal": self.goal.copy()}, {}

    def step(self, action):
        action = np.asarray(action, np.float32)
        norm = np.linalg.norm(action)
        if norm > SPEED:
            action = action * (SPEED / norm)
        self.pos = np.clip(self.pos + action, -1.0, 1.0)
        self.t += 1
        success = bool(np.linalg.norm(self.pos - self.goal) < 0.05)
        obs = {"observation": self.pos.copy(), "goal": self.goal.copy()}
        return obs, float(success), success, self.t >= self.episode_length, {}


class TrueDynamics(nn.Module):
    """Stands in for a trained predictor: ``z_next = z + a``."""

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return z + a


def main() -> dict[str, float]:
    torch.manual_seed(0)
    env = TransformedEnv(GymWrapper(PointEnv()), InitTracker())
    env.set_seed(0)
    encoder = nn.Identity()  # your trained encoder: observation -> latent
    encode = TensorDictModule(encoder, in_keys=["observation"], out_keys=["latent"])
    encode_goal = TensorDictModule(encoder, in_keys=["goal"], out_keys=["goal_latent"])
    imagination = LatentGoalEnv(TrueDynamics(), EuclideanDistance(), latent_dim=2,
                                action_bound=SPEED)  # fmt: skip
    planner = MPPIPlanner(imagination, num_samples=128, horizon=16, iterations=2, seed=0,
                          noise_std=0.05)  # fmt: skip
    policy = TensorDictSequential(encode, encode_goal, planner)
    with torch.no_grad():
        rollout = env.rollout(60, policy, break_when_any_done=True)
    final = torch.linalg.vector_norm(rollout["next", "observation"][-1] - rollout["goal"][-1])
    success = bool(rollout["next", "terminated"].any())
    print(
        f"{rollout.shape[0]} steps, final distance to the goal {float(final):.3f}, success {success}"
    )
    return {"steps": float(rollout.shape[0]), "final_distance": float(final), "success": success}


if __name__ == "__main__":
    main()
