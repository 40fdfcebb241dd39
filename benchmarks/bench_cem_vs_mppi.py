"""MPPI against CEM on one trained checkpoint, at equal imagined transitions, side by side.

    python benchmarks/bench_cem_vs_mppi.py outputs/wb-fixed/VF/default-pcurve-seed0 [--episodes 50]

Both plan the run's evaluation problems with its learned model and distance (same encoder,
replanning period and horizon). MPPI keeps the run's planner (K samples, I iterations); CEM gets
the same K x I x H imagined transitions per plan, split as K / I_cem samples x I_cem iterations
(``--cem-iterations``, default 3) with 10 % elites. Prints success rate (95 % interval) and the
seconds of each, measured in this one process, one after the other.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))

from diagnose_planning import load_run  # noqa: E402

from torchrl_jepa.experiment import make_encode, make_planner  # noqa: E402
from torchrl_jepa.planners import evaluate  # noqa: E402


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("--episodes", type=int, default=None, help="default: the run's")
    parser.add_argument("--cem-iterations", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    run, models, _ = load_run(args.run_dir)
    encode = make_encode(models.encoder, run.train.bf16)
    mppi = make_planner(run, models.predictor, models.planning_distance, seed=run.seed)
    k, i = mppi.config.num_samples, mppi.config.iterations
    cem_k = max(2, k * i // args.cem_iterations)
    cem_run = dataclasses.replace(
        run,
        planner=dataclasses.replace(
            run.planner, name="cem", num_samples=cem_k, iterations=args.cem_iterations
        ),
    )
    cem = make_planner(cem_run, models.predictor, models.planning_distance, seed=run.seed)
    common = dict(
        episodes=args.episodes or run.eval.episodes,
        seed=run.eval.seed,
        chunk=run.eval.chunk,
        replan_every=run.eval.replan_every,
        progress=False,
    )
    print(f"{args.run_dir}: {run.approach.name} on {run.task.label}, {common['episodes']} episodes,"
          f" H={mppi.config.horizon}, replanning every {run.eval.replan_every}, {args.threads} thread(s)")  # fmt: skip
    for name, planner in ((f"MPPI K={k} I={i}", mppi),
                          (f"CEM K={cem_k} I={args.cem_iterations} elites={cem.num_elites}", cem)):  # fmt: skip
        tic = time.perf_counter()
        result = evaluate(run.task, encode, planner, **common)
        seconds = time.perf_counter() - tic
        m = result.metrics()
        print(f"  {name:<32} success {m['success_rate']:.3f} ({m['success_ci95_low']:.2f}-"
              f"{m['success_ci95_high']:.2f})  {seconds:6.1f} s")  # fmt: skip


if __name__ == "__main__":
    main()
