"""Where does a Wall run's success go? An attribution ladder on the run's evaluation problems.

    python recipes/diagnose_planning.py outputs/wb-fixed/VF_quasi/default-seed0
    python recipes/diagnose_planning.py RUN_DIR --episodes 100 --budgets 200:1 500:2 2000:4

Each row replaces learned parts of the loop by the truth, on the same problems (the run's task,
``eval.seed``), with the run's planner budget unless the row names another:

* (a) true dynamics + the true shortest-path cost: the planner's ceiling at this budget;
* (b) true dynamics + the optimal discounted value of the run's γ, ``(1 - γ^(d/ℓ)) / (1 - γ)``
  (ℓ the dataset's mean action norm): whether a value that saturates like a learned one can
  guide MPPI at all;
* (c) true dynamics + the learned distance ``d(E(render(s)), E(g))`` (a per-goal table over a
  position grid, bilinear; its error against exact encodings is reported): the value's own error;
* (d) the learned predictor + the learned distance: the run's own evaluation, then at the budgets
  ``--budgets K:replan_every`` and with fp32 instead of bf16 imagined states.

Writes ``diagnosis/ladder.md``, ``diagnosis/ladder.json`` and ``diagnosis/ladder.png`` into the
run directory. The drops between rows say whether the planner, γ, the value or the predictor
holds success back.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import torch

from torchrl_jepa.diagnostics import (
    STATE_DIM,
    DiscountedValueCost,
    GeodesicCost,
    LearnedDistanceTable,
    TrueWallDynamics,
    read_wall_state,
)
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.experiment import (
    make_dataset,
    make_encode,
    make_models,
    make_planner,
    make_trainer,
)
from torchrl_jepa.experiment.run import load_run_config
from torchrl_jepa.io import atomic_write_json
from torchrl_jepa.metrics import wilson_interval
from torchrl_jepa.planners.mpc import evaluate
from torchrl_jepa.planners.mppi import MPPIPlanner
from torchrl_jepa.tasks import WallTask


def load_run(run_dir: Path):
    """The run's validated config and its trained models and trainer."""
    run = load_run_config(run_dir, device="cpu")  # the oracle models of the ladder are CPU tensors
    models = make_models(run)
    trainer = make_trainer(run, models)
    ckpt = run_dir / "checkpoints" / "last.pt"
    trainer.load_state_dict(torch.load(ckpt, weights_only=False, map_location="cpu")["trainer"])
    if not trainer.done:
        raise SystemExit(f"{ckpt} is not a finished training ({trainer.global_step} steps)")
    return run, models, trainer


def oracle_planner(task: WallTask, cost, run, seed: int) -> MPPIPlanner:
    env = LatentGoalEnv(
        TrueWallDynamics(task.action_bound),
        cost,
        latent_dim=STATE_DIM,
        action_bound=task.action_bound,
    )
    return MPPIPlanner(env, run.planner.preset, seed=seed, **run.planner.overrides())


def row(name: str, result, seconds: float, **extra) -> dict:
    m = result.metrics()
    k, n = int(result.success.sum()), len(result.success)
    lo, hi = wilson_interval(k, n)
    return {
        "row": name,
        "success": m["success_rate"],
        "ci95": [lo, hi],
        "episodes": n,
        "final_distance": m["mean_final_distance"],
        "seconds": seconds,
        **extra,
    }


def ladder(
    run_dir: Path,
    episodes: int | None,
    budgets: list[tuple[int, int]],
    grid_step: float,
    fp32: bool,
) -> list[dict]:
    run, models, trainer = load_run(run_dir)
    task = run.task
    if not isinstance(task, WallTask):
        raise SystemExit(f"the ladder needs Wall ground truth; {run_dir} is a {task.name} run")
    torch.set_num_threads(run.train.threads)
    replan = run.eval.replan_every
    common = dict(episodes=episodes or run.eval.episodes, seed=run.eval.seed, chunk=run.eval.chunk)
    encode = make_encode(models.encoder, run.train.bf16)
    distance = models.planning_distance
    gamma = trainer.value_gamma or 0.98
    step_length = make_dataset(run, progress=False).meta["action_norm_mean"]
    table = LearnedDistanceTable(encode, distance, grid_step=grid_step)
    rows = []

    def measure(name, planner, encoder, replan_every=replan, **extra):
        tic = time.perf_counter()
        result = evaluate(task, encoder, planner, replan_every=replan_every, **common)
        rows.append(row(name, result, time.perf_counter() - tic, **extra))
        print(f"{name:<58} success {rows[-1]['success']:.3f}  ({rows[-1]['seconds']:.0f} s)")

    p = make_planner(run, models.predictor, distance, seed=run.seed).config
    budget = f"K={p.num_samples} H={p.horizon} replan {replan}"
    measure(
        f"(a) true dynamics + true geodesic [{budget}]",
        oracle_planner(task, GeodesicCost(), run, run.seed),
        read_wall_state,
    )
    measure(
        f"(b) true dynamics + optimal value, gamma {gamma} [{budget}]",
        oracle_planner(task, DiscountedValueCost(gamma, step_length), run, run.seed),
        read_wall_state,
    )
    problems = task.evaluation_problems(1, run.eval.seed)
    exactness = table.interpolation_error(problems.goal[0], tuple(problems.layouts[0].tolist()))
    measure(
        f"(c) true dynamics + learned distance [{budget}]",
        oracle_planner(task, table, run, run.seed),
        read_wall_state,
        table_error=exactness,
        grid_step=grid_step,
    )
    measure(
        f"(d) learned predictor + learned distance [{budget}]",
        make_planner(run, models.predictor, distance, seed=run.seed),
        encode,
    )
    for k, every in budgets:
        run_k = dataclasses.replace(run, planner=dataclasses.replace(run.planner, num_samples=k))
        measure(
            f"(d) learned model, K={k} H={p.horizon} replan {every}",
            make_planner(run_k, models.predictor, distance, seed=run.seed),
            encode,
            replan_every=every,
            num_samples=k,
        )
    if fp32 and run.planner.bf16:
        run_32 = dataclasses.replace(run, planner=dataclasses.replace(run.planner, bf16=False))
        measure(
            f"(d) learned model, fp32 imagined states [{budget}]",
            make_planner(run_32, models.predictor, distance, seed=run.seed),
            encode,
        )
    return rows


def write_report(run_dir: Path, rows: list[dict]) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = run_dir / "diagnosis"
    out.mkdir(exist_ok=True)
    atomic_write_json(out / "ladder.json", {"rows": rows})
    lines = [
        f"# Planning ladder of `{run_dir}`",
        "",
        "| row | success (95 % CI) | final distance (px) | seconds |",
        "|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = r["ci95"]
        lines.append(
            f"| {r['row']} | {r['success']:.2f} ({lo:.2f}–{hi:.2f}) | {r['final_distance']:.1f} | {r['seconds']:.0f} |"
        )
    err = next((r["table_error"] for r in rows if "table_error" in r), None)
    if err:
        lines += [
            "",
            f"Row (c) table: grid {next(r['grid_step'] for r in rows if 'grid_step' in r)} px, bilinear;"
            f" |table − exact| mean {err['mean_abs_error']:.3f}, max {err['max_abs_error']:.3f}"
            f" at a mean learned distance of {err['mean_distance']:.2f} (500 random free positions,"
            " first problem's goal).",
        ]
    (out / "ladder.md").write_text("\n".join(lines) + "\n")
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(rows) + 1.2))
    names = [r["row"] for r in rows][::-1]
    values = [r["success"] for r in rows][::-1]
    errs = [
        [r["success"] - r["ci95"][0] for r in rows][::-1],
        [r["ci95"][1] - r["success"] for r in rows][::-1],
    ]
    ax.barh(names, values, xerr=errs, color="tab:blue", alpha=0.8, capsize=3)
    ax.set_xlim(0, 1)
    ax.set_xlabel("success rate (95 % Wilson interval)")
    ax.tick_params(axis="y", labelsize=7)
    fig.tight_layout()
    fig.savefig(out / "ladder.png", dpi=120)
    plt.close(fig)
    return out


def parse_budget(text: str) -> tuple[int, int]:
    try:
        k, every = text.split(":")
        return int(k), int(every)
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"a budget is K:replan_every, e.g. 500:2, got {text!r}"
        ) from err


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dir", type=Path)
    parser.add_argument(
        "--episodes", type=int, default=None, help="problems (default: the run's eval.episodes)"
    )
    parser.add_argument(
        "--budgets",
        type=parse_budget,
        nargs="*",
        default=[],
        help="extra (d) rows, K:replan_every (paper's grid: 200:1 200:2 200:4 500:1 ... 2000:4)",
    )
    parser.add_argument("--grid-step", type=float, default=1.0, help="row (c) table spacing (px)")
    parser.add_argument("--no-fp32", action="store_true", help="skip the fp32 row")
    args = parser.parse_args(argv)
    if not (args.run_dir / "checkpoints" / "last.pt").is_file():
        raise SystemExit(f"{args.run_dir} has no checkpoints/last.pt")
    rows = ladder(args.run_dir, args.episodes, args.budgets, args.grid_step, not args.no_fp32)
    out = write_report(args.run_dir, rows)
    print(json.dumps({"written": str(out)}))


if __name__ == "__main__":
    main()
