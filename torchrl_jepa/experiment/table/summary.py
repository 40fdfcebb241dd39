"""The README's short form of Table 2, written between two marker lines."""

from __future__ import annotations

from torchrl_jepa.experiment.table.cells import Cell, Table
from torchrl_jepa.experiment.table.columns import column_label
from torchrl_jepa.experiment.table.format import md_table
from torchrl_jepa.experiment.table.sections import progress_line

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
        *md_table(["Approach", *labels], rows),
        "",
        f"MPC success rate, scale `{table.scale_name}`, {table.runs_finished} of"
        f" {table.runs_asked} runs (seeds {list(table.seeds)}) finished; the 95 % intervals,"
        f" value quality, the paper's claims checked, the ladders and the budget: [{full}]({full}).",
        "",
        progress_line(table),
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
