"""Example 1: learn a goal-conditioned distance with ``ValueDistanceLoss`` on your own env.

A gymnasium grid world (11 x 11 cells, a wall down the middle with one door, float observations
``(x, y) / 10``) is explored by a random policy through a TorchRL ``Collector``; the transitions go
into a stock ``TensorDictReplayBuffer`` with a ``SliceSampler``, and a plain Adam loop trains an
MLP encoder with L_VF (IQL expectile loss, ``V(s, g) = -||E(s) - E(g)||``). The learned distance
is then compared with the true shortest-path (BFS) distance by Spearman's rank correlation, and
with the raw observations' Euclidean distance as a baseline::

    python examples/value_distance_grid.py [--steps 1500] [--ema]

``--ema`` uses an EMA target encoder (``target_encoder=True`` + ``SoftUpdate``) instead of the
default stop-gradient target.
"""

from __future__ import annotations

import argparse
from collections import deque

import gymnasium as gym
import numpy as np
import torch
from torch import nn
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, SliceSampler, TensorDictReplayBuffer
from torchrl.envs import GymWrapper
from torchrl.envs.utils import RandomPolicy
from torchrl.objectives import SoftUpdate

from torchrl_jepa import EuclideanDistance, ValueDistanceLoss

SIZE, WALL, DOOR = 11, 5, 8  # the wall is column x = WALL, open at y = DOOR
MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]])


def free(cell) -> bool:
    x, y = cell
    return 0 <= x < SIZE and 0 <= y < SIZE and (x != WALL or y == DOOR)


class GridWorld(gym.Env):
    """Random-walk grid world: 4 moves, blocked by the borders and the wall."""

    def __init__(self, episode_length: int = 64):
        self.observation_space = gym.spaces.Dict(
            observation=gym.spaces.Box(0.0, 1.0, (2,), np.float32),
            cell=gym.spaces.Box(
                0, SIZE * SIZE - 1, (), np.int64
            ),  # the state's identity: 1[s != g]
        )
        self.action_space = gym.spaces.Discrete(4)
        self.episode_length = episode_length

    def _obs(self):
        return {"observation": (self.pos / (SIZE - 1)).astype(np.float32),
                "cell": np.int64(self.pos[0] * SIZE + self.pos[1])}  # fmt: skip

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        cells = [c for c in np.ndindex(SIZE, SIZE) if free(c)]
        self.pos = np.array(cells[self.np_random.integers(len(cells))])
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        nxt = self.pos + MOVES[int(action)]
        if free(nxt):
            self.pos = nxt
        self.t += 1
        return self._obs(), 0.0, False, self.t >= self.episode_length, {}


def bfs_distances() -> tuple[np.ndarray, np.ndarray]:
    """Free cells ``[N, 2]`` and their shortest-path distances ``[N, N]``."""
    cells = [c for c in np.ndindex(SIZE, SIZE) if free(c)]
    index = {c: i for i, c in enumerate(cells)}
    dist = np.full((len(cells), len(cells)), np.inf)
    for i, start in enumerate(cells):
        dist[i, i], queue = 0, deque([start])
        while queue:
            c = queue.popleft()
            for m in MOVES:
                n = (c[0] + m[0], c[1] + m[1])
                if free(n) and dist[i, index[n]] == np.inf:
                    dist[i, index[n]] = dist[i, index[c]] + 1
                    queue.append(n)
    return np.array(cells), dist


def spearman(a: torch.Tensor, b: torch.Tensor) -> float:
    """Spearman's rank correlation of two flat tensors (no tie correction)."""
    ra, rb = (x.argsort().argsort().double() for x in (a, b))
    return float(torch.corrcoef(torch.stack([ra, rb]))[0, 1])


def collect(frames: int, seed: int = 0) -> TensorDictReplayBuffer:
    """Random-policy transitions in a replay buffer of ``[B, 17]`` windows (16 transitions)."""
    env = GymWrapper(GridWorld())
    env.set_seed(seed)
    collector = Collector(env, RandomPolicy(env.action_spec), frames_per_batch=1024,
                          total_frames=frames)  # fmt: skip
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(frames),
        sampler=SliceSampler(slice_len=17, traj_key=("collector", "traj_ids"),
                             output_layout="batch_time"),  # [B, 17], not flat [B * 17]
        batch_size=64 * 17,
    )  # fmt: skip
    for batch in collector:
        buffer.extend(batch.reshape(-1))
    collector.shutdown()
    return buffer


def train(buffer, steps: int = 1500, ema: bool = False, seed: int = 0) -> tuple[nn.Module, list]:
    torch.manual_seed(seed)
    encoder = nn.Sequential(nn.Linear(2, 128), nn.GELU(), nn.Linear(128, 128), nn.GELU(),
                            nn.Linear(128, 16))  # fmt: skip
    loss = ValueDistanceLoss(encoder, EuclideanDistance(), gamma=0.98, expectile=0.8,
                             num_random_goals=16, target_encoder=ema)  # fmt: skip
    loss.set_keys(pixels="observation", episode="cell", step="cell")  # the state's identity
    updater = SoftUpdate(loss, tau=0.005) if ema else None
    optimizer = torch.optim.Adam(loss.parameters(), lr=2.8e-3)  # the paper's
    history = []
    for _ in range(steps):
        out = loss(buffer.sample())
        optimizer.zero_grad()
        out["loss_value"].backward()
        optimizer.step()
        if updater is not None:
            updater.step()
        history.append(out["loss_value"].item())
    return encoder, history


@torch.no_grad()
def evaluate(encoder: nn.Module) -> dict[str, float]:
    """Spearman of the learned and of the raw distance with the BFS distance, over all pairs
    of free cells (and over the pairs on opposite sides of the wall)."""
    cells, true = bfs_distances()
    obs = torch.as_tensor(cells / (SIZE - 1), dtype=torch.float32)
    z = encoder(obs)
    learned, raw = torch.cdist(z, z), torch.cdist(obs, obs)
    true = torch.as_tensor(true)
    pairs = ~torch.eye(len(cells), dtype=torch.bool)
    across = pairs & torch.as_tensor((cells[:, None, 0] < WALL) & (cells[None, :, 0] > WALL))
    return {
        "spearman": spearman(learned[pairs], true[pairs]),
        "spearman_across_wall": spearman(learned[across], true[across]),
        "raw_spearman": spearman(raw[pairs], true[pairs]),
        "raw_spearman_across_wall": spearman(raw[across], true[across]),
    }


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--frames", type=int, default=20480)
    parser.add_argument("--ema", action="store_true", help="EMA target encoder (SoftUpdate)")
    args = parser.parse_args(argv)
    buffer = collect(args.frames)
    encoder, history = train(buffer, args.steps, ema=args.ema)
    result = evaluate(encoder)
    print(f"L_VF {history[0]:.3f} -> {np.mean(history[-50:]):.3f} in {args.steps} steps")
    print(", ".join(f"{k} {v:.3f}" for k, v in result.items()))
    return result


if __name__ == "__main__":
    main()
