"""Table 2 of the paper from finished runs of ``recipes/offline_vf_jepa.py``: Markdown and PNG.

The tests render tables from fake runs::

    from torchrl_jepa.experiment.table import collect_table, write_table
    table = collect_table("outputs", ["wb"], ["VF_quasi", "VF"], seeds=[0, 1, 2], scale_name="cpu")
    table.cells["VF", "wb"].mean

A run counts only when its ``metrics.json`` exists and parses (:func:`finished`) and, when the
caller says what the table asks (``expected``), was made at those settings; a cell without any
such run reads "not run", a cell with fewer seeds than asked says "(2/3 seeds)". Nothing is
filled in from elsewhere: the paper's numbers are shown beside the measured ones, never instead.
Columns are tasks (``"wb"``) or Wall tasks in another layout mode (``"wb-random"``, beyond the
paper); :class:`Variant` rows (one approach with some overrides) are shown apart from the cells.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from torchrl_jepa.experiment.table.cells import (
    APPROACH_ORDER,
    PAPER_TABLE2,
    Cell,
    ExpectedConfig,
    Table,
    Variant,
    collect,
    collect_table,
    collect_variants,
    settings_differences,
)
from torchrl_jepa.experiment.table.claims import CLAIMS, COLUMN_CLAIMS, kendall_tau
from torchrl_jepa.experiment.table.columns import (
    RUN_DIR_TEMPLATE,
    TASK_ORDER,
    column_label,
    column_task,
    hydra_run_dir,
    is_paper_protocol,
    parse_column,
    run_dir_for,
)
from torchrl_jepa.experiment.table.figure import render_png
from torchrl_jepa.experiment.table.format import format_cell, format_measured
from torchrl_jepa.experiment.table.markdown import render_markdown
from torchrl_jepa.experiment.table.run_files import finished, load_ladder, load_metrics
from torchrl_jepa.experiment.table.sections import machine_info
from torchrl_jepa.experiment.table.summary import render_summary, replace_summary
from torchrl_jepa.io import atomic_write_bytes


def write_table(
    outputs: str | os.PathLike,
    results: str | os.PathLike,
    columns: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    scale_name: str,
    command: str | None = None,
    expected: ExpectedConfig | None = None,
    extra_columns: dict[str, Sequence[str]] | None = None,
    variants: Sequence[Variant] = (),
    readme: str | os.PathLike | None = None,
) -> tuple[Path, Path, Table]:
    """Render ``results/table2.md`` and ``results/table2.png`` from the runs under ``outputs``
    (see :func:`collect_table`; with ``expected``, only runs at the table's settings count);
    with ``readme``, also the short table into that file's ``table2`` block
    (:func:`render_summary`, linking to ``table2.md`` relative to the README)."""
    table = collect_table(
        outputs, columns, approaches, seeds, scale_name, expected, extra_columns, variants
    )
    results = Path(results)
    md, png = results / "table2.md", results / "table2.png"
    readme_text = None
    if readme is not None:  # checked before anything is written
        readme = Path(readme)
        link = Path(os.path.relpath(md.resolve(), readme.resolve().parent)).as_posix()
        readme_text = replace_summary(readme.read_text(), render_summary(table, full=link))
    atomic_write_bytes(md, render_markdown(table, command=command).encode())
    atomic_write_bytes(png, render_png(table))
    if readme_text is not None:
        atomic_write_bytes(readme, readme_text.encode())
    return md, png, table


__all__ = [
    "APPROACH_ORDER",
    "CLAIMS",
    "COLUMN_CLAIMS",
    "PAPER_TABLE2",
    "RUN_DIR_TEMPLATE",
    "TASK_ORDER",
    "Cell",
    "ExpectedConfig",
    "Table",
    "Variant",
    "collect",
    "collect_table",
    "collect_variants",
    "column_label",
    "column_task",
    "finished",
    "format_cell",
    "format_measured",
    "hydra_run_dir",
    "is_paper_protocol",
    "kendall_tau",
    "load_ladder",
    "load_metrics",
    "machine_info",
    "parse_column",
    "render_markdown",
    "render_summary",
    "replace_summary",
    "render_png",
    "run_dir_for",
    "settings_differences",
    "write_table",
]
