"""``table2.md``: the cells, the ordering against the paper and its claims checked (computed in
:mod:`~torchrl_jepa.experiment.table.claims`), the variants, the ladders, the runs counted and
left out, the budget and the machine; and the README's short table."""

from __future__ import annotations

import platform
import statistics
import sys
from collections.abc import Iterable, Sequence
from datetime import UTC, datetime
from typing import Any

from torchrl_jepa.device import available_cores, cpu_model
from torchrl_jepa.experiment.table.cells import (
    LADDER_ROWS,
    WALL_TASKS,
    Cell,
    Table,
    column_label,
    column_task,
    is_paper_protocol,
)
from torchrl_jepa.experiment.table.claims import (
    Z_CRITICAL,
    claim_rows,
    column_claim_lines,
    ladder_verdict,
    ordering_rows,
)


def format_measured(cell: Cell) -> str:
    """``"0.613 ± 0.042 [0.57, 0.66] (3 seeds)"`` (mean ± std over seeds, the pooled 95 %
    interval), ``"0.600 ± n/a [0.46, 0.72] (1/3 seeds)"`` or ``"not run"``."""
    if not cell.runs:
        return "not run"
    asked = len(cell.seeds_asked)
    seeds = f"{cell.n} seeds" if cell.n == asked else f"{cell.n}/{asked} seeds"
    if cell.n == 1 and asked == 1:
        seeds = "1 seed"
    std = "n/a" if cell.std is None else f"{cell.std:.3f}"
    interval = cell.pooled_interval
    pooled = "" if interval is None else f" [{interval[0]:.2f}, {interval[1]:.2f}]"
    return f"{cell.mean:.3f} ± {std}{pooled} ({seeds})"


def format_cell(cell: Cell | None) -> str:
    """The Markdown cell: measured success, the paper's, and (Wall) the mean Spearman; ``–``
    for an approach not asked in that column."""
    if cell is None:
        return "–"
    parts = [format_measured(cell)]
    if is_paper_protocol(cell.task):  # the paper has no other layout modes
        parts.append("paper " + ("n/a" if cell.paper is None else f"{cell.paper:.2f}"))
    if cell.base_task in WALL_TASKS and cell.runs:
        rho = cell.spearman
        parts.append("Spearman " + ("n/a" if rho is None else f"{rho:.2f}"))
    return " · ".join(parts)


def _distinct(values: Iterable[Any]) -> str:
    seen: list[str] = []
    for value in values:
        text = str(value)
        if text not in seen:
            seen.append(text)
    return ", ".join(seen) if seen else "-"


def _duration(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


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
                _distinct(layout_of(m) for m in runs),
                _distinct(m.get("scale", "?") for m in runs),
                _distinct(b.get("num_trajectories", "?") for b in budgets),
                _distinct(b.get("encoder", "?") for b in budgets),
                _distinct(sorted({b.get("train_steps", "?") for b in budgets}, key=str)),
                _distinct(b.get("batch_size", "?") for b in budgets),
                _distinct(m["mpc"].get("episodes", "?") for m in runs),
                _distinct(b.get("planner", "?") for b in budgets),
                f"{_duration(statistics.fmean(total))} per run, {_duration(sum(total))} in all",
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


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def render_markdown(table: Table, machine: str | None = None, command: str | None = None) -> str:
    """Table 2 as Markdown: rows = approaches, columns = tasks (then the extra columns), then
    the ordering, the claims, the variants, the runs left out, the budget and the machine."""
    labels = [column_label(c) for c in table.columns]
    rows = [
        [a, *(format_cell(table.cells.get((a, c))) for c in table.columns)]
        for a in table.approaches
    ]
    paper_columns = [c for c in table.columns if c not in table.extra_columns]
    lines = [
        f"# Table 2: MPC success rate ({', '.join(labels)})",
        "",
        f"Scale `{table.scale_name}`, seeds {list(table.seeds)}:"
        f" {table.runs_finished}/{table.runs_asked} runs finished.",
        "",
        *_md_table(["Approach", *labels], rows),
        "",
        "Each cell: measured success rate, mean ± sample standard deviation over the finished seeds"
        " (n/a for a single seed), [the 95 % Wilson interval of all its seeds' episodes pooled],"
        " with the number of seeds; `paper`: the paper's Table 2; `Spearman` (WS, WB): mean"
        " Spearman correlation of -V(s, g) with the true shortest-path distance (value quality)."
        ' "not run": no finished run (no parseable metrics.json); "–": not asked in that column.'
        " Nothing is copied from the paper into the measured numbers.",
        "",
        *(
            [
                "Columns beyond the paper: "
                + ", ".join(column_label(c) for c in table.extra_columns)
                + " (trained on a random layout per trajectory, evaluated on held-out layouts;"
                " the paper has no such column).",
                "",
            ]
            if table.extra_columns
            else []
        ),
        *ordering_section(table.cells, paper_columns, table.approaches),
        *claims_section(table.cells, table.columns),
        *variants_section(table),
        *ladders_section(table),
        *runs_section(table),
        *off_settings_section(table),
        "## Budget used (from the runs' metrics.json)",
        "",
        *_md_table(
            [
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
            ],
            budget_rows(table.cells, table.columns),
        ),
        "",
        "## Machines",
        "",
        "Rendered on: " + (machine if machine is not None else machine_info()) + ".",
        "",
        machines_line(table),
        "",
        f"Rendered {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}"
        + (f" by `{command}`." if command else "."),
        "",
    ]
    return "\n".join(lines)


#: The block of a README that :func:`render_summary` fills (``reproduce_table.py readme=...``).
SUMMARY_BEGIN = "<!-- table2:begin -->"
SUMMARY_END = "<!-- table2:end -->"


def _summary_cell(cell: Cell | None) -> str:
    if cell is None:
        return "–"
    if not cell.runs:
        text = "not run"
    else:
        std = "" if cell.std is None else f" ± {cell.std:.2f}"
        text = f"**{cell.mean:.2f}**{std} ({cell.n} seed{'s' if cell.n > 1 else ''})"
    return text + ("" if cell.paper is None else f" · paper {cell.paper:.2f}")


def render_summary(table: Table, full: str = "results/table2.md") -> str:
    """The short form of the table for a README: mean ± std over seeds beside the paper's
    number, and how many runs are in; the intervals, Spearman, claims and budget are in
    ``full``. Holds nothing that changes unless the runs do (no date)."""
    labels = [column_label(c) for c in table.columns]
    rows = [
        [a, *(_summary_cell(table.cells.get((a, c))) for c in table.columns)]
        for a in table.approaches
    ]
    lines = [
        *_md_table(["Approach", *labels], rows),
        "",
        f"MPC success rate, scale `{table.scale_name}`, {table.runs_finished} of"
        f" {table.runs_asked} runs (seeds {list(table.seeds)}) finished; the 95 % intervals,"
        f" value quality, the paper's claims checked, the ladders and the budget: [{full}]({full}).",
    ]
    return "\n".join(lines)


def replace_summary(text: str, summary: str) -> str:
    """``text`` (a README) with the block between :data:`SUMMARY_BEGIN` and
    :data:`SUMMARY_END` replaced by ``summary``."""
    begin, end = text.find(SUMMARY_BEGIN), text.find(SUMMARY_END)
    if begin < 0 or end < begin:
        raise ValueError(
            f"the README has no {SUMMARY_BEGIN} ... {SUMMARY_END} block to write the table into"
        )
    return f"{text[: begin + len(SUMMARY_BEGIN)]}\n{summary}\n{text[end:]}"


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
        *_md_table(["Task", "approaches with both numbers", "Kendall τ (paper vs measured)"], rows),
        "",
    ]


def claims_section(cells: dict[tuple[str, str], Cell], columns: Sequence[str]) -> list[str]:
    """The paper's claims checked per column (:func:`claim_rows`), then across columns."""
    return [
        "## The paper's claims, checked",
        "",
        *_md_table(["Claim", *(column_label(c) for c in columns)], claim_rows(cells, columns)),
        "",
        "A claim holds in a column when every comparison goes its way, fails when one goes"
        ' against it, is tied when none does and some are equal; "within noise" when a deciding'
        f" difference is below |z| = {Z_CRITICAL} (two-proportion z over the two cells' pooled"
        " episodes: more seeds or episodes would be needed to tell).",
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
        overrides = " ".join(f"`{o}`" for o in v.overrides) or "none"
        row = [f"{v.label} ({v.name}: {overrides})"]
        for column in columns:
            cell = table.variant_cells.get((v.name, column))
            ref = table.cells.get((v.approach, column))
            text = format_cell(cell)
            if cell is not None and ref is not None and ref.runs:
                text += f" · table's {v.approach} {ref.mean:.3f}"
            row.append(text)
        rows.append(row)
    return [
        "## Variants (labelled extra rows, not cells)",
        "",
        *_md_table(["Variant", *(column_label(c) for c in columns)], rows),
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
        " holds success back.",
        "",
        *_md_table(
            ["Row", "Column", "seed", "(a)", "(b)", "(c)", "(d)", "the largest drop points at"],
            rows,
        ),
        "",
    ]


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
                    f"{_duration(seconds.get('train', 0.0))} + {_duration(seconds.get('eval', 0.0))}"
                    f" = {_duration(total)}",
                    machine_of(m),
                ]
            )
    if not rows:
        return []
    return [
        "## Runs counted",
        "",
        *_md_table(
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
