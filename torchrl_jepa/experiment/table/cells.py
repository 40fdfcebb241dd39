"""The cells of Table 2: which finished runs count, and what they say.

A cell is one approach in one column (a task in a layout mode:
:mod:`~torchrl_jepa.experiment.table.columns`). A *variant* is a labelled extra row: one
approach at the table's settings plus some overrides, in its own run directories, never a cell
of the table.
"""

from __future__ import annotations

import os
import re
import statistics
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from torchrl_jepa.experiment.identity import config_differences, result_config
from torchrl_jepa.experiment.table.columns import is_paper_protocol, parse_column, run_dir_for
from torchrl_jepa.experiment.table.run_files import load_ladder, load_metrics
from torchrl_jepa.metrics import wilson_interval

# Table 1 order (the same as torchrl_jepa.approaches.APPROACHES; a test checks it).
APPROACH_ORDER: tuple[str, ...] = (
    "Contrastive",
    "Regressive",
    "pred_VCReg",
    "pred_EMA",
    "VF",
    "VF_pred",
    "VF_quasi",
    "VF_quasi_pred",
    "VF_VCReg",
    "VF_VCReg_pred",
)

# The paper's Table 2: MPC success rates (its protocol: each task in its default layout).
PAPER_TABLE2: dict[str, dict[str, float]] = {
    "Contrastive": {"ws": 0.49, "wb": 0.59, "maze": 0.50},
    "Regressive": {"ws": 0.54, "wb": 0.57, "maze": 0.46},
    "pred_VCReg": {"ws": 0.55, "wb": 0.89, "maze": 0.54},
    "pred_EMA": {"ws": 0.46, "wb": 0.43, "maze": 0.04},
    "VF": {"ws": 0.63, "wb": 0.94, "maze": 0.49},
    "VF_pred": {"ws": 0.55, "wb": 0.75, "maze": 0.49},
    "VF_quasi": {"ws": 0.71, "wb": 0.96, "maze": 0.63},
    "VF_quasi_pred": {"ws": 0.61, "wb": 0.85, "maze": 0.43},
    "VF_VCReg": {"ws": 0.49, "wb": 0.75, "maze": 0.39},
    "VF_VCReg_pred": {"ws": 0.47, "wb": 0.67, "maze": 0.39},
}


@dataclass(frozen=True)
class Variant:
    """A labelled extra row: ``approach`` at the table's settings plus ``overrides`` (recipe
    overrides, e.g. ``train.loss.value.gamma=0.93``), run on ``columns`` with ``seeds``, in run directories
    ``<scale>-<name>-seed<k>``. Never a cell of the table. ``paper``: the paper's number for it
    (None: its Table-2 cell's, where the approach has one); ``beside``: the table's approaches
    whose cells its row shows (default: its own approach's)."""

    name: str
    approach: str
    label: str
    columns: tuple[str, ...]
    seeds: tuple[int, ...]
    overrides: tuple[str, ...] = ()
    paper: float | None = None
    beside: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not re.fullmatch(r"[A-Za-z0-9_]+", self.name):
            raise ValueError(
                f"variant name must be letters, digits and '_' (it names run directories),"
                f" got {self.name!r}"
            )
        if not self.columns or not self.seeds:
            raise ValueError(f"variant {self.name!r} needs at least one column and one seed")
        for column in self.columns:
            parse_column(column)
        if self.paper is not None and not 0 <= self.paper <= 1:
            raise ValueError(f"variant {self.name!r}: paper must be a success rate in [0, 1]")
        unknown = [a for a in self.beside if a not in APPROACH_ORDER]
        if unknown:
            raise ValueError(
                f"variant {self.name!r}: beside names {unknown}, not approaches of the table"
                f" ({', '.join(APPROACH_ORDER)})"
            )


@dataclass
class Cell:
    """The finished runs of one (approach, column) among the seeds asked."""

    task: str  # the column: a task (default layout) or <task>-<layout>
    approach: str
    seeds_asked: tuple[int, ...]
    runs: dict[int, dict[str, Any]] = field(default_factory=dict)  # seed -> metrics
    # seed -> "key: run -> table" of finished runs made at other settings (never counted)
    off_settings: dict[int, list[str]] = field(default_factory=dict)
    # seed -> the attribution ladder of a counted run that has one (see load_ladder)
    ladders: dict[int, dict[str, dict[str, Any]]] = field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.runs)

    @property
    def success(self) -> list[float]:
        return [float(self.runs[s]["mpc"]["success_rate"]) for s in sorted(self.runs)]

    @property
    def mean(self) -> float | None:
        return statistics.fmean(self.success) if self.runs else None

    @property
    def std(self) -> float | None:
        """Sample standard deviation over seeds (ddof=1); None for fewer than two seeds."""
        return statistics.stdev(self.success) if self.n >= 2 else None

    @property
    def pooled_counts(self) -> tuple[int, int] | None:
        """``(successes, episodes)`` over all seeds' episodes pooled (None without runs, or when
        a run does not say how many episodes it had)."""
        if not self.runs:
            return None
        successes = total = 0
        for metrics in self.runs.values():
            episodes = metrics["mpc"].get("episodes")
            if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes <= 0:
                return None
            successes += round(float(metrics["mpc"]["success_rate"]) * episodes)
            total += episodes
        return successes, total

    @property
    def pooled_interval(self) -> tuple[float, float] | None:
        """95 % Wilson interval of the success rate over all seeds' episodes pooled (None when
        :attr:`pooled_counts` is)."""
        counts = self.pooled_counts
        return None if counts is None else wilson_interval(*counts)

    @property
    def spearman(self) -> float | None:
        """Mean Spearman value quality over the seeds that report it (Wall only)."""
        values = [
            float(m["value_quality"]["spearman"])
            for m in self.runs.values()
            if isinstance(m.get("value_quality"), dict)
            and isinstance(m["value_quality"].get("spearman"), (int, float))
        ]
        return statistics.fmean(values) if values else None

    @property
    def base_task(self) -> str:
        return parse_column(self.task)[0]

    @property
    def paper(self) -> float | None:
        """The paper's number, for a column in the paper's protocol (default layout)."""
        if not is_paper_protocol(self.task):
            return None
        return PAPER_TABLE2.get(self.approach, {}).get(self.base_task)


#: ``expected(column, approach, seed[, variant])``: the resolved recipe config the table asks of
#: that run (``variant`` is passed for a variant's runs only)
ExpectedConfig = Callable[..., dict[str, Any]]


def settings_differences(metrics: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    """``"key: run -> table"`` for every setting that can change results (all but
    :data:`~torchrl_jepa.experiment.identity.IGNORED_KEYS`) in which a finished run differs from the
    table's config; a run that stored no config differs in ``config``."""
    stored = metrics.get("config")
    if not isinstance(stored, dict) or not stored:
        return ["config: (none stored) -> the table's"]
    return config_differences(result_config(stored), result_config(expected))


def _cell(
    outputs: str | os.PathLike,
    column: str,
    approach: str,
    seeds: Sequence[int],
    scale_name: str,
    expected: ExpectedConfig | None,
    variant: Variant | None = None,
) -> Cell:
    cell = Cell(column, approach, tuple(seeds))
    name = variant.name if variant else None
    for seed in seeds:
        run_dir = run_dir_for(outputs, column, approach, scale_name, seed, name)
        metrics = load_metrics(run_dir)
        if metrics is None:
            continue
        if expected is None:
            diffs = []
        else:
            asked = expected(column, approach, seed, **({"variant": variant} if variant else {}))
            diffs = settings_differences(metrics, asked)
        if diffs:
            cell.off_settings[seed] = diffs
            continue
        cell.runs[seed] = metrics
        if (ladder := load_ladder(run_dir)) is not None:
            cell.ladders[seed] = ladder
    return cell


def collect(
    outputs: str | os.PathLike,
    columns: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    scale_name: str,
    expected: ExpectedConfig | None = None,
) -> dict[tuple[str, str], Cell]:
    """``{(approach, column): Cell}`` from the finished runs under ``outputs``. With
    ``expected``, a run whose stored config differs from ``expected(column, approach, seed)`` is
    not a cell's run: it is listed in the cell's ``off_settings`` with the differences."""
    return {
        (approach, column): _cell(outputs, column, approach, seeds, scale_name, expected)
        for approach in approaches
        for column in columns
    }


def collect_variants(
    outputs: str | os.PathLike,
    variants: Sequence[Variant],
    scale_name: str,
    expected: ExpectedConfig | None = None,
) -> dict[tuple[str, str], Cell]:
    """``{(variant name, column): Cell}`` of each variant's finished runs (checked against
    ``expected(column, approach, seed, variant=variant)``)."""
    return {
        (v.name, column): _cell(outputs, column, v.approach, v.seeds, scale_name, expected, v)
        for v in variants
        for column in v.columns
    }


@dataclass
class Table:
    """What ``table2.md`` / ``table2.png`` show: the cells of the paper's columns, the extra
    columns (beyond the paper, over some approaches) and the variants' rows."""

    columns: tuple[str, ...]  # the paper's columns asked, then the extra columns
    approaches: tuple[str, ...]
    seeds: tuple[int, ...]
    scale_name: str
    cells: dict[tuple[str, str], Cell]  # (approach, column); absent: not asked in that column
    extra_columns: tuple[str, ...] = ()
    variants: tuple[Variant, ...] = ()
    variant_cells: dict[tuple[str, str], Cell] = field(default_factory=dict)

    @property
    def runs_finished(self) -> int:
        return sum(c.n for c in self.cells.values())

    @property
    def runs_asked(self) -> int:
        return sum(len(c.seeds_asked) for c in self.cells.values())


def collect_table(
    outputs: str | os.PathLike,
    columns: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    scale_name: str,
    expected: ExpectedConfig | None = None,
    extra_columns: dict[str, Sequence[str]] | None = None,
    variants: Sequence[Variant] = (),
) -> Table:
    """The :class:`Table` of the finished runs under ``outputs``: ``columns`` x ``approaches``,
    each extra column over its own approaches (``{"wb-random": ["VF", ...]}``), and
    ``variants``."""
    cells = collect(outputs, columns, approaches, seeds, scale_name, expected)
    for column, names in (extra_columns or {}).items():
        cells |= collect(outputs, [column], names, seeds, scale_name, expected)
    return Table(
        columns=(*columns, *(extra_columns or {})),
        approaches=tuple(approaches),
        seeds=tuple(seeds),
        scale_name=scale_name,
        cells=cells,
        extra_columns=tuple(extra_columns or {}),
        variants=tuple(variants),
        variant_cells=collect_variants(outputs, variants, scale_name, expected),
    )
