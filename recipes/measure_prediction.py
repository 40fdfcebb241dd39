"""How right a finished run's predictor is where its planner reads it, without planning.

    python recipes/measure_prediction.py outputs/gen/wb-val/VF/spatial8-seed0
    python recipes/measure_prediction.py RUN_A RUN_B --actions planner --name prediction_planner

For each run: candidate action sequences from problem starts on the data's (``train``) and the
evaluation's (``eval``) layouts, run on the true dynamics and rolled out by the run's predictor
over the planner's horizon, compared in the planning distance's space
(:mod:`torchrl_jepa.experiment.prediction_quality`): the error after each step beside the true
displacement, whether the predicted cost orders the candidates as the cost of the true states
does (Spearman), and the true rank of the candidate the predicted cost picks. The same problems
and actions for every run (``--seed``), so runs compare without the episodes' noise.

``--actions data``: the candidates act like the offline data (heading random walks);
``planner``: independent Gaussian actions of the planner's initial std, clipped to the bound
(MPPI's samples around a zero mean).

Writes ``diagnosis/<name>.json`` into each run directory and prints one table over the runs,
with the run's success and its ladder's row (d) where they exist.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch

from torchrl_jepa.experiment import make_encode, prediction_quality
from torchrl_jepa.experiment.provenance import code_version
from torchrl_jepa.experiment.table.run_files import load_ladder, load_metrics
from torchrl_jepa.experiment.tools import load_trained, tool_errors_exit
from torchrl_jepa.io import atomic_write_json

ACTIONS = ("data", "planner")


def measure(
    run_dir: Path,
    actions: str,
    problems: int,
    candidates: int,
    seed: int,
    data_root: Path | None = None,
) -> dict:
    """:func:`~torchrl_jepa.experiment.prediction_quality` of the finished run ``run_dir`` at its
    planner's horizon, with ``seconds``."""
    tic = time.perf_counter()
    run, models, _ = load_trained(run_dir, data_root)
    torch.set_num_threads(run.train.threads)
    settings = run.planner.settings(run.task)
    quality = prediction_quality(
        run.task,
        make_encode(models.encoder, run.train.bf16),
        models.predictor,
        models.planning_distance,
        problems=problems,
        candidates=candidates,
        horizon=settings.horizon,
        seed=seed,
        action_std=settings.init_std if actions == "planner" else None,
    )
    if not quality:
        raise SystemExit(f"the {run.task.name} task has no prediction rollouts: nothing to measure")
    return {**quality, "seconds": time.perf_counter() - tic}


def planning_results(run_dir: Path) -> tuple[float | None, float | None]:
    """The run's success and its ladder's row (d) (None where not measured)."""
    metrics, ladder = load_metrics(run_dir), load_ladder(run_dir)
    success = metrics["mpc"]["success_rate"] if metrics else None
    return success, ladder["(d)"]["success"] if ladder else None


def table(results: dict[Path, dict]) -> str:
    """One markdown row per run: the eval split's measures, the train split's relative error."""
    lines = [
        "| run | success | ladder (d) | eval: error step 1 / last | relative | cost Spearman"
        " | choice rank | train: relative | eval: one step from the truth, per kind (relative)"
        " | s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    fmt = lambda x: "–" if x is None else f"{x:.2f}"  # noqa: E731
    for run_dir, q in results.items():
        e, t = q["eval"], q["train"]
        success, row_d = planning_results(run_dir)
        lines.append(
            f"| {run_dir} | {fmt(success)} | {fmt(row_d)} | {e['error_first']:.2f} /"
            f" {e['error_last']:.2f} | {e['relative_error']:.3f} | {e['cost_spearman']:.3f}"
            f" | {e['choice_rank']:.3f} | {t['relative_error']:.3f} | {_per_kind(e)}"
            f" | {q['seconds']:.0f} |"
        )
    return "\n".join(lines)


def _per_kind(split: dict) -> str:
    """``free 0.12 (n 683), wall 0.95 (n 105), ...``: the one-step error per kind of step over
    the mean free step, with the steps counted (``–`` where the task does not label steps)."""
    kinds = {k: v for k, v in split.get("one_step", {}).items() if isinstance(v, dict)}
    fmt = lambda x: "–" if x is None else f"{x:.2f}"  # noqa: E731
    return ", ".join(f"{k} {fmt(v['relative'])} (n {v['count']})" for k, v in kinds.items()) or "–"


@tool_errors_exit
def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("run_dirs", type=Path, nargs="+")
    parser.add_argument("--actions", choices=ACTIONS, default="data", help="(default: data)")
    parser.add_argument("--problems", type=int, default=16, help="problems per split (16)")
    parser.add_argument("--candidates", type=int, default=16, help="sequences per problem (16)")
    parser.add_argument("--seed", type=int, default=0, help="the rollouts' seed (0)")
    parser.add_argument(
        "--name", default=None, help="report stem under diagnosis/ (default: prediction[_planner])"
    )
    parser.add_argument(
        "--data-root", type=Path, default=None, help="where the runs' datasets are cached"
    )
    args = parser.parse_args(argv)
    name = args.name or ("prediction" if args.actions == "data" else "prediction_planner")
    if not name.isidentifier():
        parser.error(f"--name must be a plain file stem (letters, digits, _), got {name!r}")
    for flag, value, least in (("--problems", args.problems, 1), ("--seed", args.seed, 0),
                               ("--candidates", args.candidates, 2)):  # fmt: skip
        if value < least:
            parser.error(f"{flag} must be >= {least}, got {value}")
    results = {}
    for run_dir in args.run_dirs:
        q = measure(
            run_dir, args.actions, args.problems, args.candidates, args.seed, args.data_root
        )
        (run_dir / "diagnosis").mkdir(exist_ok=True)
        atomic_write_json(run_dir / "diagnosis" / f"{name}.json", {**q, "code": code_version()})
        results[run_dir] = q
        print(f"{run_dir}: eval relative error {q['eval']['relative_error']:.3f}", flush=True)
    print(table(results))


if __name__ == "__main__":
    main()
