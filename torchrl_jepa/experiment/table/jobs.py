"""The runs of Table 2: which (column, approach, seed[, variant]) jobs a table asks, which are
still pending, and how they group into hydra multiruns (one per layout mode and variant)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from torchrl_jepa.experiment.table.cells import APPROACH_ORDER, Variant
from torchrl_jepa.experiment.table.columns import (
    TASK_ORDER,
    is_paper_protocol,
    parse_column,
    run_dir_for,
)
from torchrl_jepa.experiment.table.commands import check_extra
from torchrl_jepa.experiment.table.run_files import finished
from torchrl_jepa.tasks import get_task


@dataclass(frozen=True, order=True)
class Job:
    """One run: ``task`` is a table column (``"wb"``, ``"wb-random"``); ``variant`` names the
    variant whose run it is (None: a cell's run)."""

    task: str
    approach: str
    seed: int
    variant: str | None = None


@dataclass(frozen=True)
class Group:
    """The Cartesian product ``tasks x approaches x seeds`` in one layout mode (None: the tasks'
    default) and of one variant (None: the table's cells): one hydra multirun, with
    ``overrides`` (the layout's and the variant's) on every run."""

    tasks: tuple[str, ...]
    approaches: tuple[str, ...]
    seeds: tuple[int, ...]
    layout: str | None = None
    variant: str | None = None
    overrides: tuple[str, ...] = ()

    @property
    def jobs(self) -> list[Job]:
        columns = [t if self.layout is None else f"{t}-{self.layout}" for t in self.tasks]
        return [
            Job(c, a, s, self.variant) for c in columns for a in self.approaches for s in self.seeds
        ]


def seed_list(seeds: int | Iterable[int]) -> list[int]:
    """``3`` -> ``[0, 1, 2]``; an explicit list is kept (sorted, without duplicates)."""
    if isinstance(seeds, int):
        if seeds < 1:
            raise ValueError(f"seeds must be >= 1 (or a list of seeds), got {seeds}")
        return list(range(seeds))
    out = sorted({int(s) for s in seeds})
    if not out:
        raise ValueError("seeds is an empty list")
    return out


def ordered(names: Iterable[str], order: Sequence[str], what: str) -> list[str]:
    """``names`` validated against ``order`` and sorted in it (Table-1 order for approaches)."""
    names = list(dict.fromkeys(names))
    unknown = [n for n in names if n not in order]
    if unknown:
        raise ValueError(f"unknown {what} {unknown}; valid: {list(order)}")
    if not names:
        raise ValueError(f"no {what} asked")
    return sorted(names, key=order.index)


def ordered_columns(columns: Iterable[str], layout: str | None = None) -> list[str]:
    """Table columns validated (:func:`parse_column`) and sorted by task (Table 2's order), the
    default layout first; with ``layout``, a bare task with layout modes becomes
    ``<task>-<layout>``."""
    out = []
    for column in dict.fromkeys(columns):
        task, mode = parse_column(column)
        if mode is None and layout is not None and get_task(task).layout_modes:
            column = f"{task}-{layout}"
            parse_column(column)  # an unknown layout mode names itself
        out.append(column)
    if not out:
        raise ValueError("no tasks asked")

    def key(column: str) -> tuple[int, bool, str]:
        task, _ = parse_column(column)
        rank = TASK_ORDER.index(task) if task in TASK_ORDER else len(TASK_ORDER)
        return rank, not is_paper_protocol(column), column

    return sorted(dict.fromkeys(out), key=key)


def all_jobs(
    columns: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    variant: str | None = None,
) -> list[Job]:
    return [Job(c, a, s, variant) for c in columns for a in approaches for s in seeds]


def extra_columns_asked(
    extra: dict[str, Sequence[str]], columns: Sequence[str], approaches: Sequence[str]
) -> dict[str, list[str]]:
    """The extra columns (``{"wb-random": [approaches]}``) on the tasks asked, each over the
    approaches asked among its own (columns left with none are dropped)."""
    tasks = {parse_column(c)[0] for c in columns}
    out = {}
    for column in ordered_columns(extra) if extra else []:
        names = [a for a in approaches if a in set(extra[column])]
        if parse_column(column)[0] in tasks and names and column not in columns:
            out[column] = names
    return out


def variants_asked(
    variants: dict[str, dict[str, Any]], columns: Sequence[str], approaches: Sequence[str]
) -> list[Variant]:
    """The configured variants (``{name: {approach, label, columns, seeds, overrides, paper,
    beside}}``, :class:`~torchrl_jepa.experiment.table.cells.Variant`) of an
    approach asked, or of an approach outside Table 1 (``two_level``: never a cell), on the
    tasks asked (variants left with no column are dropped)."""
    tasks = {parse_column(c)[0] for c in columns}
    out = []
    for name, spec in variants.items():
        spec = dict(spec)
        keys = {"approach", "label", "columns", "seeds", "overrides", "paper", "beside"}
        unknown = sorted(set(spec) - keys)
        if unknown or "approach" not in spec:
            raise ValueError(
                f"variant {name!r} needs 'approach' and takes 'label', 'columns', 'seeds',"
                f" 'overrides', 'paper', 'beside'; got {sorted(spec)}"
            )
        check_extra(spec.get("overrides", ()), f"variants.{name}.overrides")
        variant = Variant(
            name=name,
            approach=spec["approach"],
            label=spec.get("label") or f"{spec['approach']} ({name})",
            columns=tuple(ordered_columns(spec.get("columns", ["wb"]))),
            seeds=tuple(seed_list(spec.get("seeds", 1))),
            overrides=tuple(map(str, spec.get("overrides", ()))),
            paper=None if spec.get("paper") is None else float(spec["paper"]),
            beside=tuple(map(str, spec.get("beside", ()))),
        )
        kept = tuple(c for c in variant.columns if parse_column(c)[0] in tasks)
        asked = variant.approach in approaches or variant.approach not in APPROACH_ORDER
        if asked and kept:
            out.append(dataclasses.replace(variant, columns=kept))
    return out


def ladders_asked(ladders: dict[str, Sequence[str]], jobs: Sequence[Job], seed: int) -> list[Job]:
    """The runs whose attribution ladder (``recipes/diagnose_planning.py``) the table asks:
    ``{column: [approaches]}`` at one ``seed``, kept where that run is among the table's
    ``jobs`` (any column: the ladder has Wall and Maze oracles, :mod:`torchrl_jepa.diagnostics`)."""
    asked = set(jobs)
    out = []
    for column in ordered_columns(ladders) if ladders else []:
        out += [
            job for a in dict.fromkeys(ladders[column]) if (job := Job(column, a, seed)) in asked
        ]
    return out


def table_jobs(
    columns: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    extra_columns: dict[str, Sequence[str]] | None = None,
    variants: Sequence[Variant] = (),
) -> list[Job]:
    """Every run of the table: its cells, the extra columns' and the variants'."""
    jobs = all_jobs(columns, approaches, seeds)
    for column, names in (extra_columns or {}).items():
        jobs += all_jobs([column], names, seeds)
    for v in variants:
        jobs += all_jobs(v.columns, [v.approach], v.seeds, v.name)
    return jobs


def job_run_dir(outputs: str | os.PathLike, job: Job, scale_name: str) -> Path:
    return run_dir_for(outputs, job.task, job.approach, scale_name, job.seed, job.variant)


def pending_jobs(jobs: Sequence[Job], outputs: str | os.PathLike, scale_name: str) -> list[Job]:
    """The jobs whose run directory has no parseable ``metrics.json`` (:func:`table.finished`)."""
    return [job for job in jobs if not finished(job_run_dir(outputs, job, scale_name))]


def job_overrides(column: str, variant: Variant | None = None) -> list[str]:
    """The recipe overrides of a column's layout mode and of a variant."""
    _, layout = parse_column(column)
    return [*([f"task.layout={layout}"] if layout else []), *(variant.overrides if variant else ())]


def group_jobs(
    jobs: Sequence[Job], mode: str = "task", variants: Sequence[Variant] = ()
) -> list[Group]:
    """Cartesian groups (one hydra multirun each) that cover ``jobs``; tasks with nothing to run
    are left out. Runs of another layout mode or variant are in groups of their own.

    ``mode="task"``: per task, the approaches with any pending seed times those seeds; a finished
    run inside that product is reported and skipped by the recipe in well under a second, and
    fewer, larger multiruns keep parallel launchers busy. ``mode="exact"``: per task, the
    approaches with the same pending seeds form one group, so the groups cover exactly ``jobs``
    (no finished run is even started: the choice for SLURM, where each one is an allocation).
    Either way, groups with the same approaches and seeds are merged across tasks: with nothing
    finished, a single multirun per layout mode and variant.
    """
    if mode not in ("task", "exact"):
        raise ValueError(f"grouping must be 'task' or 'exact', got {mode!r}")
    by_name = {v.name: v for v in variants}
    kinds = dict.fromkeys((parse_column(j.task)[1], j.variant) for j in jobs)
    groups = []
    for layout, variant in kinds:
        mine = [j for j in jobs if (parse_column(j.task)[1], j.variant) == (layout, variant)]
        overrides = tuple(job_overrides(mine[0].task, by_name.get(variant)))
        for tasks, approaches, seeds in _boxes(mine, mode):
            groups.append(Group(tasks, approaches, seeds, layout, variant, overrides))
    return groups


def _boxes(jobs: Sequence[Job], mode: str) -> list[tuple[tuple[str, ...], ...]]:
    """``(tasks, approaches, seeds)`` products covering ``jobs`` (all of one layout, variant)."""
    tasks = list(dict.fromkeys(parse_column(job.task)[0] for job in jobs))
    boxes: list[tuple[str, tuple[str, ...], tuple[int, ...]]] = []
    for task in tasks:
        mine = [job for job in jobs if parse_column(job.task)[0] == task]
        if mode == "task":
            approaches = tuple(dict.fromkeys(job.approach for job in mine))
            boxes.append((task, approaches, tuple(sorted({job.seed for job in mine}))))
            continue
        by_seeds: dict[tuple[int, ...], list[str]] = {}
        for approach in dict.fromkeys(job.approach for job in mine):
            seeds = tuple(sorted({job.seed for job in mine if job.approach == approach}))
            by_seeds.setdefault(seeds, []).append(approach)
        boxes += [(task, tuple(a), seeds) for seeds, a in by_seeds.items()]
    merged: dict[tuple[tuple[str, ...], tuple[int, ...]], list[str]] = {}
    for task, approaches, seeds in boxes:
        merged.setdefault((approaches, seeds), []).append(task)
    return [(tuple(t), a, s) for (a, s), t in merged.items()]
