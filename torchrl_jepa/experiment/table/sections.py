"""The sections of ``table2.md`` below the table: the ordering against the paper and its claims
checked (computed in :mod:`~torchrl_jepa.experiment.table.claims`), the variants, the ladders,
the runs counted and left out, the budget and the machines."""

from __future__ import annotations

import platform
import statistics
import sys
from collections.abc import Sequence
from typing import Any

from torchrl_jepa.device import available_cores, cpu_model
from torchrl_jepa.experiment.table.cells import Cell, Table
from torchrl_jepa.experiment.table.claims import (
    Z_CRITICAL,
    claim_rows,
    column_claim_lines,
    ladder_verdict,
    ordering_rows,
)
from torchrl_jepa.experiment.table.columns import column_label, column_task
from torchrl_jepa.experiment.table.format import distinct, duration, format_cell, md_table
from torchrl_jepa.experiment.table.run_files import LADDER_ROWS


def progress_line(table: Table) -> str:
    """The runs finished per column; for a column not complete, which approaches each seed has
    (``Maze 12/30 (seed 0: all 10; seed 1: 2 of 10, VF, VF_quasi; seed 2: none)``)."""
    parts = []
    for column in table.columns:
        cells = [cell for (_, c), cell in table.cells.items() if c == column]
        finished, asked = sum(c.n for c in cells), sum(len(c.seeds_asked) for c in cells)
        part = f"{column_label(column)} {finished}/{asked}"
        if finished < asked:
            seeds = sorted({s for c in cells for s in c.seeds_asked})
            part += f" ({'; '.join(_seed_progress(cells, seed) for seed in seeds)})"
        parts.append(part)
    return "Runs finished per column: " + " · ".join(parts) + "."


def _seed_progress(cells: Sequence[Cell], seed: int) -> str:
    asked = [c for c in cells if seed in c.seeds_asked]
    done = [c.approach for c in asked if seed in c.runs]
    if len(done) == len(asked):
        return f"seed {seed}: all {len(asked)}"
    if not done:
        return f"seed {seed}: none"
    if 2 * len(done) > len(asked):
        missing = [c.approach for c in asked if seed not in c.runs]
        return f"seed {seed}: {len(done)} of {len(asked)}, all but {', '.join(missing)}"
    return f"seed {seed}: {len(done)} of {len(asked)}, {', '.join(done)}"


def ordering_section(
    cells: dict[tuple[str, str], Cell], columns: Sequence[str], approaches: Sequence[str]
) -> list[str]:
    """Per column, Kendall's tau between the paper's ordering of the approaches and ours (over
    the approaches with both numbers); empty when no column has two such approaches."""
    rows = ordering_rows(cells, columns, approaches)
    if not rows:
        return []
    return [
        "## Ordering against the paper",
        "",
        *md_table(["Task", "approaches with both numbers", "Kendall τ (paper vs measured)"], rows),
        "",
    ]


def claims_section(cells: dict[tuple[str, str], Cell], columns: Sequence[str]) -> list[str]:
    """The paper's claims checked per column (:func:`claim_rows`), then across columns."""
    return [
        "## The paper's claims, checked",
        "",
        *md_table(["Claim", *(column_label(c) for c in columns)], claim_rows(cells, columns)),
        "",
        "A claim holds in a column when every comparison goes its way, fails when one goes"
        " against it, is tied when none does and some are equal. It holds beyond noise when"
        " every comparison is beyond noise, fails beyond noise when one comparison against it is;"
        f' otherwise "within noise" (|z| < {Z_CRITICAL}, two-proportion z over the two cells\''
        " pooled episodes: more seeds or episodes would be needed to tell).",
        "",
        *column_claim_lines(cells, columns),
    ]


def variants_section(table: Table) -> list[str]:
    """The variants' rows (labelled, never cells), beside the table's cell of their approach."""
    if not table.variants:
        return []
    columns = list(dict.fromkeys(c for v in table.variants for c in v.columns))
    rows = []
    for v in table.variants:
        overrides = " ".join(f"`{o}`" for o in v.overrides) or "the table's settings"
        row = [f"{v.label} ({v.name}: {overrides})"]
        for column in columns:
            cell = table.variant_cells.get((v.name, column))
            text = format_cell(cell, paper=v.paper)
            for approach in v.beside or (v.approach,):
                ref = table.cells.get((approach, column))
                if cell is not None and ref is not None and ref.runs:
                    text += f" · table's {approach} {ref.mean:.3f}"
            row.append(text)
        rows.append(row)
    return [
        "## Variants (labelled extra rows, not cells)",
        "",
        *md_table(["Variant", *(column_label(c) for c in columns)], rows),
        "",
    ]


def ladders_section(table: Table) -> list[str]:
    """The attribution ladders of the counted runs that have one (``diagnose_planning.py``):
    success with each learned part replaced by the truth, on the run's own problems."""
    rows = []
    for (row, column), cell in [*table.cells.items(), *table.variant_cells.items()]:
        for seed, ladder in sorted(cell.ladders.items()):
            rates = []
            for letter, _ in LADDER_ROWS:
                entry = ladder[letter]
                low, high = entry.get("ci95") or (None, None)
                interval = f" [{low:.2f}, {high:.2f}]" if low is not None else ""
                rates.append(f"{entry['success']:.2f}{interval}")
            rows.append([row, column_label(column), str(seed), *rates, ladder_verdict(ladder)])
    if not rows:
        return []
    return [
        "## Attribution ladders (`recipes/diagnose_planning.py RUN_DIR`)",
        "",
        "Success on the run's own evaluation problems, at its planner budget, as learned parts are"
        " replaced by the truth: (a) true dynamics + true shortest-path cost, (b) true dynamics +"
        " the optimal discounted value of the run's γ, (c) true dynamics + the learned distance,"
        " (d) the learned predictor + the learned distance (the run's own loop; it differs from"
        " the cell by the planner's sampling noise only). The largest drop names the part that"
        " holds success back. On the Maze the true dynamics are the ball's exact free-space step"
        " with walls as sliding contacts (MuJoCo's to first order,"
        " `torchrl_jepa.tasks.maze.oracles`).",
        "",
        *md_table(
            ["Row", "Column", "seed", "(a)", "(b)", "(c)", "(d)", "the largest drop points at"],
            rows,
        ),
        "",
    ]


def runs_section(table: Table) -> list[str]:
    """Every run counted (cells, then variants): its success with its own 95 % interval, the
    Spearman value quality, its wall-clock and the machine it was made on."""
    rows = []
    for (row, column), cell in [*table.cells.items(), *table.variant_cells.items()]:
        for seed in sorted(cell.runs):
            m = cell.runs[seed]
            mpc, seconds = m["mpc"], m.get("seconds", {})
            low, high = mpc.get("success_ci95_low"), mpc.get("success_ci95_high")
            interval = f" [{low:.2f}, {high:.2f}]" if low is not None and high is not None else ""
            rho = m.get("value_quality", {}).get("spearman")
            total = sum(v for v in seconds.values() if isinstance(v, (int, float)))
            rows.append(
                [
                    row,
                    column_label(column),
                    str(seed),
                    f"{mpc['success_rate']:.2f}{interval} of {mpc.get('episodes', '?')}",
                    "-" if rho is None else f"{rho:.2f}",
                    f"{duration(seconds.get('train', 0.0))} + {duration(seconds.get('eval', 0.0))}"
                    f" = {duration(total)}",
                    machine_of(m),
                ]
            )
    if not rows:
        return []
    return [
        "## Runs counted",
        "",
        *md_table(
            [
                "Row",
                "Column",
                "seed",
                "success [95 % CI] of episodes",
                "Spearman",
                "train + MPC = wall-clock",
                "machine",
            ],
            rows,
        ),  # fmt: skip
        "",
    ]


def off_settings_section(table: Table) -> list[str]:
    """The finished runs left out of their cells because they were made at other settings."""
    lines = []
    for (row, column), cell in [*table.cells.items(), *table.variant_cells.items()]:
        for seed, diffs in sorted(cell.off_settings.items()):
            shown = "; ".join(diffs[:4]) + (f"; … ({len(diffs)} in all)" if len(diffs) > 4 else "")
            lines.append(f"- {row} / {column} seed {seed}: {shown}")
    if not lines:
        return []
    return [
        "## Runs left out (not at the table's settings: `setting: run -> table`)",
        "",
        *lines,
        "",
    ]


def layout_of(metrics: dict) -> str:
    """The layout mode a run used: ``fixed``, ``random``, ``-`` (Maze), or — for Wall runs from
    before layout modes existed — a random layout per trajectory, evaluated on random layouts."""
    if "layout" in metrics:
        return metrics["layout"] or "-"
    has_modes = bool(column_task(metrics.get("task", "wb")).layout_modes)
    return "random (all layouts, before modes)" if has_modes else "-"


def budget_rows(cells: dict[tuple[str, str], Cell], columns: Sequence[str]) -> list[list[str]]:
    """One row per column with the budget its finished runs used (distinct values listed)."""
    rows = []
    for column in columns:
        runs = [m for (_, c), cell in cells.items() if c == column for m in cell.runs.values()]
        if not runs:
            rows.append([column_label(column), "0", *["-"] * 9])
            continue
        budgets = [m.get("budget", {}) for m in runs]
        total = [
            sum(v for v in m.get("seconds", {}).values() if isinstance(v, (int, float)))
            for m in runs
        ]
        rows.append(
            [
                column_label(column),
                str(len(runs)),
                distinct(layout_of(m) for m in runs),
                distinct(m.get("scale", "?") for m in runs),
                distinct(b.get("num_trajectories", "?") for b in budgets),
                distinct(b.get("encoder", "?") for b in budgets),
                distinct(sorted({b.get("train_steps", "?") for b in budgets}, key=str)),
                distinct(b.get("batch_size", "?") for b in budgets),
                distinct(m["mpc"].get("episodes", "?") for m in runs),
                distinct(b.get("planner", "?") for b in budgets),
                f"{duration(statistics.fmean(total))} per run, {duration(sum(total))} in all",
            ]
        )
    return rows


def machine_info() -> str:
    """Platform, CPU model and count, Python and torch versions of this machine."""
    try:
        from importlib.metadata import version

        torch_version = version("torch")
    except Exception:  # noqa: BLE001 - not installed: say so
        torch_version = "not installed"
    return (
        f"{platform.platform()}; {cpu_model()}; {available_cores()} CPU cores available; "
        f"Python {sys.version.split()[0]}; torch {torch_version}"
    )


def machine_of(metrics: dict[str, Any]) -> str:
    """``"AMD EPYC (AVX2)"``: the CPU (its ISA) of the session that wrote a run's metrics, or
    ``"not recorded"`` (runs from before 2026-12-17); a GPU run names its device."""
    machine = metrics.get("machine")
    if not isinstance(machine, dict):
        return "not recorded"
    device = str(machine.get("device", ""))
    if device.startswith("cuda"):
        return device
    return f"{machine.get('cpu', '?')} ({machine.get('isa', '?')})"


def machines_line(table: Table) -> str:
    """The machines the counted runs were made on, with their counts."""
    counts: dict[str, int] = {}
    for cell in [*table.cells.values(), *table.variant_cells.values()]:
        for metrics in cell.runs.values():
            name = machine_of(metrics)
            counts[name] = counts.get(name, 0) + 1
    if not counts:
        return "The runs: none yet."
    return (
        "The runs: "
        + "; ".join(f"{n} ({k} run{'s' * (k > 1)})" for n, k in counts.items())
        + (
            ". Wall-clock times compare only between runs of one kind of machine (the CPU types"
            " differ 2-3x)."
        )
    )


def budget_section(table: Table) -> list[str]:
    """The budget the counted runs used, per column (:func:`budget_rows`)."""
    header = [
        "Column",
        "runs",
        "layout",
        "scale",
        "data (traj.)",
        "encoder",
        "train steps (all phases)",
        "batch",
        "eval episodes",
        "planner (MPPI)",
        "wall-clock",
    ]
    return [
        "## Budget used (from the runs' metrics.json)",
        "",
        *md_table(header, budget_rows(table.cells, table.columns)),
        "",
    ]


def machines_section(table: Table, machine: str | None = None) -> list[str]:
    """The machine rendering the table (``machine``, else :func:`machine_info`) and those the
    runs were made on."""
    return [
        "## Machines",
        "",
        "Rendered on: " + (machine if machine is not None else machine_info()) + ".",
        "",
        machines_line(table),
        "",
    ]
