"""``table2.md``: the cells (rows = approaches, columns = tasks), then the sections of
:mod:`~torchrl_jepa.experiment.table.sections`."""

from __future__ import annotations

from datetime import UTC, datetime

from torchrl_jepa.experiment.table.cells import Table
from torchrl_jepa.experiment.table.columns import column_label
from torchrl_jepa.experiment.table.format import format_cell, md_table
from torchrl_jepa.experiment.table.sections import (
    budget_section,
    claims_section,
    ladders_section,
    machines_section,
    off_settings_section,
    ordering_section,
    progress_line,
    runs_section,
    variants_section,
)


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
        progress_line(table),
        "",
        *md_table(["Approach", *labels], rows),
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
        *budget_section(table),
        *machines_section(table, machine),
        f"Rendered {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}"
        + (f" by `{command}`." if command else "."),
        "",
    ]
    return "\n".join(lines)
