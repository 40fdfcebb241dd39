"""Where does a run's success go? An attribution ladder on the run's evaluation problems.

    python recipes/diagnose_planning.py outputs/wb-fixed/VF_quasi/default-seed0
    python recipes/diagnose_planning.py RUN_DIR --episodes 100 --budgets 200:1 500:2 2000:4
    python recipes/diagnose_planning.py RUN_DIR --rows none --budgets 200:4:16 --name horizon
    python recipes/diagnose_planning.py RUN_DIR --rows ad --planner noise_std=1.5 --name std1_5
    python recipes/diagnose_planning.py outputs/maze/VF/table-seed0

Each row replaces learned parts of the loop by the truth, on the same problems (the run's task,
``eval.seed``), with the run's planner budget unless the row names another:

* (a) true dynamics + the true shortest-path cost: the planner's ceiling at this budget;
* (b) true dynamics + the optimal discounted value of the run's γ, ``(1 - γ^(d/ℓ)) / (1 - γ)``
  (ℓ the dataset's mean action norm): whether a value that saturates like a learned one can
  guide MPPI at all;
* (c) true dynamics + the learned distance ``d(E(render(s)), E(g))`` (a per-goal table over a
  position grid, bilinear; its error against exact encodings is reported): the value's own error;
* (d) the learned predictor + the learned distance: the run's own evaluation, then at the budgets
  ``--budgets K:replan_every[:horizon]`` and with fp32 instead of bf16 imagined states.

``--rows`` keeps some of the rows (``--rows d``: the learned model's only, no oracle; ``none``:
only the ``--budgets`` rows, which always run);
``--planner KEY=VALUE ...`` changes the run's planner settings for every row (the oracles' and
the learned model's): a budget key (``num_samples``, ``horizon``, ``iterations``) or a key of the
planner's block (``noise_std``, ``temperature``, ``top_k``, ...: ``planner.<name>.*``), validated
as the recipe validates them; the report records them (``planner`` in its JSON).
``--name`` names the report's files (``diagnosis/<name>.{json,md,png}``, default ``ladder``).
``--layouts data`` draws the problems from the layouts of the run's data instead of the held-out
ones (:meth:`Task.on_data_layouts <torchrl_jepa.tasks.Task.on_data_layouts>`; default name
``ladder_data``): beside the ladder on the held-out layouts it tells a generalisation gap from a
model that fails where it was trained.

Each task brings its oracles (:meth:`Task.planning_oracles <torchrl_jepa.tasks.Task.planning_oracles>`).
Wall runs (WS, WB, either layout mode) use :mod:`torchrl_jepa.tasks.wall.oracles`: the simulator
itself and exact geodesics. Maze runs use :mod:`torchrl_jepa.tasks.maze.oracles`: the ball's exact
free-space step with walls as sliding contacts (MuJoCo's contacts to first order, so row (a) is
the ceiling of a near-true model), the path through the doorways' midpoints (the geodesic up to
corner cutting), ℓ the mean free-space step, and a row-(c) table of the learned latents over a
0.1-unit position grid (≈ 1 px) plus the encoder's velocity term. On a noisy Wall
(``task.noise`` σ > 0) rows (a)-(c) plan the expected cost over the step noise: the oracle latent
carries 8 particles, each stepped by the simulator with its own seeded noise, and every cost is
their mean (:mod:`torchrl_jepa.tasks.wall.particles`). A door that may be closed
(``task.door_closed`` p) stays open in the oracles: behind a closed one a cross-wall goal is
never reached whatever the plan, so a plan's expected reaching cost for it, ``(1 - p) ·
cost_open + p · const``, has the door-open argmin (those episodes are unsolvable; see
``success_rate_solvable``).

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
from typing import Any

import torch
from torch import nn
from torchrl.modules.planners import MPCPlannerBase

from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.experiment import (
    build_planner,
    make_encode,
    make_planner,
    value_gamma,
)
from torchrl_jepa.experiment.config import ConfigError
from torchrl_jepa.experiment.provenance import code_version
from torchrl_jepa.experiment.tools import load_trained, read_dataset, tool_errors_exit
from torchrl_jepa.io import atomic_write_json
from torchrl_jepa.metrics import wilson_interval
from torchrl_jepa.planners.mpc import evaluate
from torchrl_jepa.planners.registry import BUDGET_FIELDS, get_planner
from torchrl_jepa.tasks import Oracles


def _interpolation(table_error: dict) -> str:
    """How the row (c) table interpolates (the Maze's velocity grid for a non-affine encoder)."""
    if table_error.get("velocity") == "grid":
        step = table_error["velocity_step"]
        return f"x a velocity grid of {step:g} per axis, quadrilinear"
    return "bilinear"


def oracles_of(run, encode, distance, gamma: float, grid_step: float | None) -> Oracles:
    """The run's task's oracles (:meth:`~torchrl_jepa.tasks.Task.planning_oracles`); ``grid_step``
    None: the task's default."""
    task = run.task
    try:
        return task.planning_oracles(
            encode,
            distance,
            gamma,
            problems=task.evaluation_problems(1, run.eval.seed),
            action_norm=read_dataset(run).meta["action_norm_mean"],
            grid_step=grid_step,
            bf16=run.train.bf16,
        )
    except NotImplementedError as err:
        raise SystemExit(str(err)) from None


def oracle_planner(oracles: Oracles, cost: nn.Module, run, seed: int) -> MPCPlannerBase:
    """The run's planner (its ``planner.name`` and settings, the recipe's builder) on the true
    dynamics and ``cost``."""
    env = LatentGoalEnv(
        oracles.dynamics,
        cost,
        latent_dim=oracles.state_dim,
        action_dim=run.task.action_dim,
        action_bound=run.task.action_bound,
    )
    return build_planner(run, env, seed)


def ladder_gamma(run) -> float:
    """Row (b)'s γ: the run's value loss's, as its config resolved it; for an approach without
    a value loss, the paper's VF γ (Euclidean), which a learned value of it would have (the γ
    of the run's value quality, :func:`~torchrl_jepa.experiment.value_gamma`)."""
    return value_gamma(run)


def with_planner(run, changes: dict[str, Any]):
    """``run`` with ``changes`` over its planner settings: budget keys (:data:`BUDGET_FIELDS`)
    and keys of its planner's block (``planner.<name>.*``). Raises :class:`ConfigError` naming
    an unknown key or a bad value (the recipe's validation)."""
    if not changes:
        return run
    planner = run.planner
    valid = [*BUDGET_FIELDS, *get_planner(planner.name).option_fields]
    unknown = sorted(set(changes) - set(valid))
    if unknown:
        raise ConfigError(
            f"--planner: the {planner.name} planner has no setting {unknown[0]!r}; valid: {valid}"
        )
    budget = {k: v for k, v in changes.items() if k in BUDGET_FIELDS}
    block = {k: v for k, v in changes.items() if k not in BUDGET_FIELDS}
    options = {**planner.options, planner.name: {**planner.options.get(planner.name, {}), **block}}
    try:
        planner = dataclasses.replace(planner, **budget, options=options)
        planner.settings(run.task)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"--planner: {err}") from None
    return dataclasses.replace(run, planner=planner)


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
    budgets: list[tuple[int, int, int | None]],
    grid_step: float | None,
    fp32: bool,
    data_root: Path | None = None,
    rows_asked: str = "abcd",
    layouts: str = "eval",
    planner: dict[str, Any] | None = None,
) -> tuple[list[dict], str]:
    """The ladder's rows, and the units of its distances. The run's dataset (for its mean step
    length) is read from ``data_root`` (default: the run's ``data.root``, relative to the
    working directory); it must exist (the tool never generates one). ``layouts="data"``: the
    problems come from the data's layouts; ``planner``: settings over the run's planner's
    (:func:`with_planner`), for every row."""
    run, models, trainer = load_trained(run_dir, data_root)
    run = with_planner(run, planner or {})
    if layouts == "data":
        try:
            run = dataclasses.replace(run, task=run.task.on_data_layouts())
        except NotImplementedError as err:
            raise SystemExit(str(err)) from None
    task = run.task
    torch.set_num_threads(run.train.threads)
    replan = run.eval.replan_every
    common = dict(episodes=episodes or run.eval.episodes, seed=run.eval.seed, chunk=run.eval.chunk)
    encode = make_encode(models.encoder, run.train.bf16)
    distance = models.planning_distance
    gamma = ladder_gamma(run)
    oracles = oracles_of(run, encode, distance, gamma, grid_step)
    rows = []

    def measure(name, planner, encoder, replan_every=replan, **extra):
        tic = time.perf_counter()
        result = evaluate(task, encoder, planner, replan_every=replan_every, **common)
        rows.append(row(name, result, time.perf_counter() - tic, **extra))
        print(f"{name:<58} success {rows[-1]['success']:.3f}  ({rows[-1]['seconds']:.0f} s)")

    p = run.planner.settings(run.task)
    name = "" if run.planner.name == "mppi" else f"{run.planner.name.upper()} "
    shown = {k: v for k, v in (planner or {}).items() if k not in ("num_samples", "horizon")}
    changed = "".join(f", {k}={v}" for k, v in shown.items())  # K and H are in the label
    budget = f"{name}K={p.num_samples} H={p.horizon} replan {replan}{changed}"
    if "a" in rows_asked:
        measure(
            f"(a) true dynamics + true geodesic [{budget}]",
            oracle_planner(oracles, oracles.geodesic, run, run.seed),
            oracles.read_state,
        )
    if "b" in rows_asked:
        measure(
            f"(b) true dynamics + optimal value, gamma {gamma} [{budget}]",
            oracle_planner(oracles, oracles.discounted, run, run.seed),
            oracles.read_state,
        )
    if "c" in rows_asked:  # the table of learned distances costs minutes: only when asked
        measure(
            f"(c) true dynamics + learned distance [{budget}]",
            oracle_planner(oracles, oracles.table, run, run.seed),
            oracles.read_state,
            table_error=oracles.table_error,
            grid_step=oracles.table.grid_step,
        )
    if "d" in rows_asked:
        measure(
            f"(d) learned predictor + learned distance [{budget}]",
            make_planner(run, models.predictor, distance, seed=run.seed),
            encode,
        )
    for k, every, horizon in budgets:  # (d) at other budgets: whenever asked
        horizon = horizon or p.horizon
        planner_k = dataclasses.replace(run.planner, num_samples=k, horizon=horizon)
        run_k = dataclasses.replace(run, planner=planner_k)
        measure(
            f"(d) learned model, K={k} H={horizon} replan {every}{changed}",
            make_planner(run_k, models.predictor, distance, seed=run.seed),
            encode,
            replan_every=every,
            num_samples=k,
            horizon=horizon,
        )
    if "d" in rows_asked and fp32 and run.planner.bf16:
        run_32 = dataclasses.replace(run, planner=dataclasses.replace(run.planner, bf16=False))
        measure(
            f"(d) learned model, fp32 imagined states [{budget}]",
            make_planner(run_32, models.predictor, distance, seed=run.seed),
            encode,
        )
    return rows, oracles.units


def write_report(
    run_dir: Path,
    rows: list[dict],
    units: str = "px",
    name: str = "ladder",
    layouts: str = "eval",
    planner: dict[str, Any] | None = None,
) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = run_dir / "diagnosis"
    out.mkdir(exist_ok=True)
    report = {"rows": rows, "layouts": layouts, "planner": planner or {}, "code": code_version()}
    atomic_write_json(out / f"{name}.json", report)
    where = "" if layouts == "eval" else " on the layouts of its data"
    lines = [
        f"# Planning ladder of `{run_dir}`{where}",
        "",
        f"| row | success (95 % CI) | final distance ({units}) | seconds |",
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
            f"Row (c) table: grid {next(r['grid_step'] for r in rows if 'grid_step' in r)} {units},"
            f" {_interpolation(err)}; |table − exact| mean {err['mean_abs_error']:.3f}, max"
            f" {err['max_abs_error']:.3f} at a mean learned distance of {err['mean_distance']:.2f}"
            f" ({err['positions']} random free positions, first problem's goal).",
        ]
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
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
    fig.savefig(out / f"{name}.png", dpi=120)
    plt.close(fig)
    return out


def parse_budget(text: str) -> tuple[int, int, int | None]:
    """``K:replan_every[:horizon]`` as ``(K, replan_every, horizon or None)``."""
    try:
        k, every, *horizon = (int(part) for part in text.split(":"))
        if len(horizon) > 1 or min(k, every, *horizon) < 1:
            raise ValueError
        return k, every, horizon[0] if horizon else None
    except ValueError as err:
        raise argparse.ArgumentTypeError(
            f"a budget is K:replan_every[:horizon] of positive integers, e.g. 500:2 or 200:4:16,"
            f" got {text!r}"
        ) from err


def parse_setting(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` as ``(key, value)``: the value an int, a float, true / false, null or a
    string (``cost=terminal``)."""
    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier() or not value:
        raise argparse.ArgumentTypeError(
            f"a planner setting is KEY=VALUE, e.g. noise_std=1.5 or iterations=3, got {text!r}"
        )
    words = {"true": True, "false": False, "null": None, "none": None}
    if value.lower() in words:
        return key, words[value.lower()]
    for kind in (int, float):
        try:
            return key, kind(value)
        except ValueError:
            pass
    return key, value


def parse_rows(text: str) -> str:
    """Letters among ``abcd``, or ``none`` (only the ``--budgets`` rows)."""
    if text == "none":
        return ""
    if not text or set(text) - set("abcd"):
        raise argparse.ArgumentTypeError(
            f"rows are letters among abcd (e.g. cd) or none, got {text!r}"
        )
    return text


@tool_errors_exit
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
        help="extra (d) rows, K:replan_every[:horizon] (paper's grid: 200:1 200:2 ... 2000:4)",
    )
    parser.add_argument(
        "--rows", type=parse_rows, default="abcd", help="the rows to run, or none (default: abcd)"
    )
    parser.add_argument(
        "--name",
        default=None,
        help="the report's file stem under diagnosis/ (default: ladder, ladder_data)",
    )
    parser.add_argument(
        "--layouts",
        choices=("eval", "data"),
        default="eval",
        help="the problems' layouts: the evaluation's (held out) or the data's (default: eval)",
    )
    parser.add_argument(
        "--grid-step",
        type=float,
        default=None,
        help="row (c) table spacing (default: Wall 1 px, Maze 0.1 units)",
    )
    parser.add_argument(
        "--planner",
        type=parse_setting,
        nargs="*",
        default=[],
        help="planner settings for every row, KEY=VALUE (noise_std=1.5 iterations=3 ...)",
    )
    parser.add_argument("--no-fp32", action="store_true", help="skip the fp32 row")
    parser.add_argument(
        "--data-root",
        type=Path,
        default=None,
        help="where the run's dataset is cached (default: its data.root, from the working dir)",
    )
    args = parser.parse_args(argv)
    args.name = args.name or ("ladder" if args.layouts == "eval" else "ladder_data")
    if not args.name.isidentifier():
        parser.error(f"--name must be a plain file stem (letters, digits, _), got {args.name!r}")
    planner = dict(args.planner)
    if len(planner) < len(args.planner):
        parser.error("--planner: a setting is given twice")
    rows, units = ladder(
        args.run_dir,
        args.episodes,
        args.budgets,
        args.grid_step,
        not args.no_fp32,
        args.data_root,
        args.rows,
        args.layouts,
        planner,
    )
    out = write_report(args.run_dir, rows, units, args.name, args.layouts, planner)
    print(json.dumps({"written": str(out)}))


if __name__ == "__main__":
    main()
