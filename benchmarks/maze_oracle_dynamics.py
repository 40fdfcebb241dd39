"""How close the ladder's Maze dynamics (``TrueMazeDynamics``) come to MuJoCo.

    MUJOCO_GL=egl python benchmarks/maze_oracle_dynamics.py [--trials 40] [--steps 30]

Random target velocities (uniform in [-5, 5]², some beyond the speed disc, so the ball keeps
hitting walls) from the centres of one evaluation layout's open cells. Prints the position error
(cell units) of one step from MuJoCo's own state and of open-loop rollouts.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.maze import oracles as oracles
from torchrl_jepa.tasks.maze.env import MAX_SPEED, MazeEnv


def latent(pos: np.ndarray, vel: np.ndarray, cells: np.ndarray) -> torch.Tensor:
    """The oracle latent [1, 44] of one state (G left at 0: the dynamics do not read it)."""
    parts = [pos, vel, np.zeros(24), cells.reshape(-1).astype(float)]
    return torch.from_numpy(np.concatenate(parts)).float()[None]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--steps", type=int, default=30)
    args = parser.parse_args(argv)
    cells = maze.eval_layouts(1)[0]
    env = MazeEnv(cells)
    dynamics = oracles.TrueMazeDynamics(MAX_SPEED, *env.free_space_step())
    rng = np.random.default_rng(0)
    starts = np.argwhere(cells)
    one_step, rollout = [], []
    for trial in range(args.trials):
        start = maze.cell_center(starts[trial % len(starts)])
        actions = rng.uniform(-MAX_SPEED, MAX_SPEED, (args.steps, 2))
        env.reset(options={"start": start})
        state, z = latent(start, np.zeros(2), cells), latent(start, np.zeros(2), cells)
        for a in actions:
            env.move(a)
            truth = env.position
            act = torch.tensor(a[None]).float()
            one_step.append(np.abs(dynamics(state, act)[0, :2].numpy() - truth).max())
            z = dynamics(z, act)
            rollout.append(np.abs(z[0, :2].numpy() - truth).max())
            state = latent(truth, env.velocity, cells)
    env.close()
    for name, err in (("one step", one_step), (f"{args.steps}-step rollouts", rollout)):
        err = np.asarray(err)
        print(
            f"{name:<18} position error: mean {err.mean():.4f}  p99 {np.quantile(err, 0.99):.4f}"
            f"  max {err.max():.4f}  (>0.01: {(err > 0.01).mean():.1%})"
        )


if __name__ == "__main__":
    main()
