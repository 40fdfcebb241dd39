"""MuJoCo top-down Maze frames per second, llvmpipe threading side by side.

    python benchmarks/bench_maze_render.py [--frames 2000]

Each configuration runs in its own process (``LP_NUM_THREADS`` must be set before the GL context
exists): ``MazeEnv.frame()`` after a physics step, ``--frames`` times, after a warm-up. Prints
frames/s and the ratio to llvmpipe's default threading. ``torchrl_jepa.tasks.maze.env`` sets
``LP_NUM_THREADS=0`` unless the variable is already set.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

CHILD = """
import json, sys, time
import numpy as np
from torchrl_jepa.tasks.maze import MazeEnv
env = MazeEnv()
env.reset(seed=0)
rng = np.random.default_rng(0)
def step():
    a = rng.uniform(-1, 1, 2)
    env.move(a / np.linalg.norm(a) * rng.uniform(0, 5))
    env.frame()
for _ in range(100):
    step()
n = int(sys.argv[1])
t = time.perf_counter()
for _ in range(n):
    step()
print(json.dumps({"fps": n / (time.perf_counter() - t)}))
"""


def run(frames: int, lp_threads: int) -> float:
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    env["LP_NUM_THREADS"] = str(lp_threads)
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(frames)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])["fps"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--frames", type=int, default=2000)
    args = parser.parse_args()
    cores = os.cpu_count() or 1
    default = run(args.frames, cores)
    single = run(args.frames, 0)
    print(f"MazeEnv step + 64x64 top-down frame, {args.frames} frames, one process")
    print(f"  LP_NUM_THREADS={cores} (llvmpipe's default: one per core) {default:8.1f} frames/s")
    print(
        f"  LP_NUM_THREADS=0 (render in the calling thread)  {single:8.1f} frames/s"
        f"   ratio {single / default:.2f}x"
    )


if __name__ == "__main__":
    main()
