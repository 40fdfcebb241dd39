"""The table's text pieces: a cell as text, durations, Markdown tables."""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from torchrl_jepa.experiment.table.cells import Cell
from torchrl_jepa.experiment.table.columns import column_task, is_paper_protocol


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


def format_cell(cell: Cell | None, paper: float | None = None) -> str:
    """The Markdown cell: measured success, the paper's (``paper``, else the cell's Table-2
    number), and the mean Spearman where the task measures it
    (:attr:`~torchrl_jepa.tasks.Task.value_quality_metric`: Wall); ``–`` for an approach not
    asked in that column."""
    if cell is None:
        return "–"
    parts = [format_measured(cell)]
    if is_paper_protocol(cell.task):  # the paper has no other layout modes
        paper = cell.paper if paper is None else paper
        parts.append("paper " + ("n/a" if paper is None else f"{paper:.2f}"))
    if column_task(cell.task).value_quality_metric == "spearman" and cell.runs:
        rho = cell.spearman
        parts.append("Spearman " + ("n/a" if rho is None else f"{rho:.2f}"))
    return " · ".join(parts)


def distinct(values: Iterable[Any]) -> str:
    seen: list[str] = []
    for value in values:
        text = str(value)
        if text not in seen:
            seen.append(text)
    return ", ".join(seen) if seen else "-"


def duration(seconds: float) -> str:
    if seconds >= 3600:
        return f"{seconds / 3600:.1f} h"
    return f"{seconds / 60:.1f} min" if seconds >= 60 else f"{seconds:.0f} s"


def md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines
