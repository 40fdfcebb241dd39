"""The columns of Table 2 and where their runs live.

A *column* is a task in its default layout (``"ws"``, ``"wb"``, ``"maze"``: the paper's protocol)
or a Wall task in another layout mode (``"wb-random"``: random layouts, evaluated on held-out
ones).
"""

from __future__ import annotations

import os
from pathlib import Path

from torchrl_jepa.tasks import TASKS, Task, get_task

TASK_ORDER: tuple[str, ...] = ("ws", "wb", "maze")

# The run directory of one job; the reproduction passes the same layout to the recipe as
# run_dir=<outputs>/${task_attr:label}/${approach.name}/${scale_name}-seed${seed}, where the
# task's label names its layout mode (wb-fixed, wb-random; maze). A variant's runs put its name
# after the scale's: <scale>-<variant>-seed<k>.
RUN_DIR_TEMPLATE = "{outputs}/{task}/{approach}/{scale_name}-seed{seed}"


def parse_column(column: str) -> tuple[str, str | None]:
    """A column's task and layout mode: ``"wb"`` -> ``("wb", None)`` (the task's default),
    ``"wb-random"`` -> ``("wb", "random")``."""
    if column in TASKS:
        return column, None
    task, _, layout = column.rpartition("-")
    if task in TASKS and layout in get_task(task).layout_modes:
        return task, layout
    raise ValueError(
        f"unknown table column {column!r}: a task among {sorted(TASKS)}, or <task>-<layout mode>"
        " for a task with layout modes (e.g. 'wb-random')"
    )


def column_task(column: str) -> Task:
    """The task (in its layout mode) of a column."""
    task, layout = parse_column(column)
    return get_task(task).with_layout(layout)


def is_paper_protocol(column: str) -> bool:
    """True when the column is its task in the default layout, the protocol of the paper's
    numbers (``"wb"``, ``"wb-fixed"``); False for another layout mode (``"wb-random"``)."""
    task, _ = parse_column(column)
    return column_task(column).label == get_task(task).label


def column_label(column: str) -> str:
    """A column's heading: ``WB``, ``Maze``, ``WB (random layouts)``."""
    task, layout = parse_column(column)
    label = get_task(task).column
    return label if is_paper_protocol(column) else f"{label} ({layout} layouts)"


def hydra_run_dir(outputs: str | os.PathLike, variant: str | None = None) -> str:
    """:data:`RUN_DIR_TEMPLATE` in the recipe's interpolations (the recipe's ``run_dir``); with
    ``variant``, that variant's run directories."""
    return RUN_DIR_TEMPLATE.format(
        outputs=outputs,
        task="${task_attr:label}",
        approach="${approach.name}",
        scale_name="${scale_name}" + (f"-{variant}" if variant else ""),
        seed="${seed}",
    )


def run_dir_for(
    outputs: str | os.PathLike,
    column: str,
    approach: str,
    scale_name: str,
    seed: int,
    variant: str | None = None,
) -> Path:
    """The run directory of ``(column, approach, seed)`` at ``scale_name`` under ``outputs``
    (of ``variant``'s run when given)."""
    return Path(
        RUN_DIR_TEMPLATE.format(
            outputs=outputs,
            task=column_task(column).label,
            approach=approach,
            scale_name=scale_name + (f"-{variant}" if variant else ""),
            seed=seed,
        )
    )
