"""Closed-loop MPC: planning only for the episodes still running, against planning for all.

    python benchmarks/bench_mpc_running_only.py RUN_DIR [--episodes 20] [--threads 1]

Loads a finished run of ``recipes/offline_vf_jepa.py`` (its encoder, predictor, distance and
planner settings) and evaluates the same problems twice in one process: with the release's loop
(a finished episode is neither encoded nor planned for) and with every episode encoded and
planned at every replanning step (the earlier loop, patched in here). Prints both wall-clocks,
their ratio and both success rates. The trajectories are not bit-identical (an episode's MPPI
noise depends on which others are still in the batch); the success rates agree within noise.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from torchrl_jepa.experiment import make_encode, make_models, make_planner, make_trainer
from torchrl_jepa.experiment.tools import open_run
from torchrl_jepa.planners import mpc


def plan_every_episode(task, td, z_goal, done, encode, planner, steps_left, plan, shift):
    """The earlier loop's replanning: every episode, finished or not."""
    z = encode(*task.encoder_args(td))
    horizon = min(planner.horizon, steps_left)
    return planner.plan(z, z_goal, horizon=horizon, prev_plan=plan, shift=shift)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    run, state = open_run(args.run_dir)
    models = make_models(run)
    trainer = make_trainer(run, models)
    trainer.load_state_dict(state["trainer"])
    encode = make_encode(models.encoder, run.train.bf16)

    def measure(replan) -> tuple[float, float, int]:
        planner = make_planner(run, models.predictor, models.planning_distance, seed=run.seed)
        mpc._replan, saved = replan, mpc._replan
        try:
            tic = time.perf_counter()
            result = mpc.evaluate(
                run.task,
                encode,
                planner,
                episodes=args.episodes,
                seed=run.eval.seed,
                replan_every=run.eval.replan_every,
                chunk=run.eval.chunk,
                progress=False,
            )
            seconds = time.perf_counter() - tic
        finally:
            mpc._replan = saved
        executed = int(
            torch.where(result.success, result.steps_to_success, result.episode_steps).sum()
        )
        return seconds, result.metrics()["success_rate"], executed

    every = measure(plan_every_episode)
    running = measure(mpc._replan)
    cfg = make_planner(run, models.predictor, models.planning_distance, seed=run.seed).config
    print(
        f"{run.task.label} {run.approach.name}, {args.episodes} episodes of"
        f" {run.task.episode_length} steps, K={cfg.num_samples} H={cfg.horizon},"
        f" replan every {run.eval.replan_every}, {args.threads} thread(s)"
    )
    for name, (seconds, success, executed) in (
        ("every episode", every),
        ("running only", running),
    ):
        print(f"  {name:<14} {seconds:7.1f} s  success {success:.2f}  steps executed {executed}")
    print(f"  speedup (every / running only): {every[0] / running[0]:.2f}x")


if __name__ == "__main__":
    main()
