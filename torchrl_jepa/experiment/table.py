"""Table 2 of the paper from finished runs of ``recipes/offline_vf_jepa.py``: Markdown and PNG.

The tests render tables from fake runs::

    from torchrl_jepa.experiment.table import collect, write_table
    cells = collect("outputs", ["wb"], ["VF_quasi", "VF"], seeds=[0, 1, 2], scale_name="cpu")

A run counts only when its ``metrics.json`` exists and parses (:func:`finished`); a cell without
any finished run reads "not run", a cell with fewer seeds than asked says "(2/3 seeds)". Nothing is
filled in from elsewhere: the paper's numbers are shown beside the measured ones, never instead.
"""

from __future__ import annotations

import io
import json
import math
import os
import platform
import statistics
import sys
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from torchrl_jepa.experiment.run import config_differences, result_config
from torchrl_jepa.io import atomic_write_bytes
from torchrl_jepa.tasks import Task, get_task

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
TASK_ORDER: tuple[str, ...] = ("ws", "wb", "maze")


def _label(task: str) -> str:
    """A task's column label (``WS``, ``WB``, ``Maze``; the name itself if not registered)."""
    try:
        return get_task(task).column
    except ValueError:
        return task


WALL_TASKS = ("ws", "wb")  # tasks with ground-truth distances, hence a value-quality metric

# The paper's Table 2: MPC success rates.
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

# The run directory of one job; the reproduction passes the same layout to the recipe as
# run_dir=<outputs>/${task_attr:label}/${approach.name}/${scale_name}-seed${seed}, where the
# task's label names its layout mode (wb-fixed, wb-random; maze).
RUN_DIR_TEMPLATE = "{outputs}/{task}/{approach}/{scale_name}-seed{seed}"


def hydra_run_dir(outputs: str | os.PathLike) -> str:
    """:data:`RUN_DIR_TEMPLATE` in the recipe's interpolations (the recipe's ``run_dir``)."""
    return RUN_DIR_TEMPLATE.format(
        outputs=outputs,
        task="${task_attr:label}",
        approach="${approach.name}",
        scale_name="${scale_name}",
        seed="${seed}",
    )


def task_of(name: str, layout: str | None = None) -> Task:
    """The task ``name`` with the Wall layout mode ``layout`` (None: the task's default; tasks
    without layout modes ignore it)."""
    return get_task(name).with_layout(layout)


def run_dir_for(
    outputs: str | os.PathLike,
    task: str,
    approach: str,
    scale_name: str,
    seed: int,
    layout: str | None = None,
):
    """The run directory of ``(task, approach, seed)`` at ``scale_name`` under ``outputs``."""
    return Path(
        RUN_DIR_TEMPLATE.format(
            outputs=outputs,
            task=task_of(task, layout).label,
            approach=approach,
            scale_name=scale_name,
            seed=seed,
        )
    )


# ------------------------------------------------------------------------------------ runs
def load_metrics(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The run's ``metrics.json`` if it exists, parses and holds a success rate; else None."""
    try:
        metrics = json.loads((Path(run_dir) / "metrics.json").read_text())
    except (OSError, ValueError):  # missing, unreadable, truncated, not UTF-8
        return None
    if not isinstance(metrics, dict):
        return None
    mpc = metrics.get("mpc")
    rate = mpc.get("success_rate") if isinstance(mpc, dict) else None
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate):
        return None
    return metrics


def finished(run_dir: str | os.PathLike) -> bool:
    """True when ``run_dir/metrics.json`` is present and parseable (the run is done)."""
    return load_metrics(run_dir) is not None


@dataclass
class Cell:
    """The finished runs of one (approach, task) among the seeds asked."""

    task: str
    approach: str
    seeds_asked: tuple[int, ...]
    runs: dict[int, dict[str, Any]] = field(default_factory=dict)  # seed -> metrics
    # seed -> "key: run -> table" of finished runs made at other settings (never counted)
    off_settings: dict[int, list[str]] = field(default_factory=dict)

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
    def paper(self) -> float | None:
        return PAPER_TABLE2.get(self.approach, {}).get(self.task)


#: ``expected(task, approach, seed)``: the resolved recipe config the table asks of that run
ExpectedConfig = Callable[[str, str, int], dict[str, Any]]


def settings_differences(metrics: dict[str, Any], expected: dict[str, Any]) -> list[str]:
    """``"key: run -> table"`` for every setting that can change results (all but
    :data:`~torchrl_jepa.experiment.run.IGNORED_KEYS`) in which a finished run differs from the
    table's config; a run that stored no config differs in ``config``."""
    stored = metrics.get("config")
    if not isinstance(stored, dict) or not stored:
        return ["config: (none stored) -> the table's"]
    return config_differences(result_config(stored), result_config(expected))


def collect(
    outputs: str | os.PathLike,
    tasks: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    scale_name: str,
    layout: str | None = None,
    expected: ExpectedConfig | None = None,
) -> dict[tuple[str, str], Cell]:
    """``{(approach, task): Cell}`` from the finished runs under ``outputs``. With ``expected``,
    a run whose stored config differs from ``expected(task, approach, seed)`` is not a cell's
    run: it is listed in the cell's ``off_settings`` with the differences."""
    cells = {}
    for approach in approaches:
        for task in tasks:
            cell = Cell(task, approach, tuple(seeds))
            for seed in seeds:
                metrics = load_metrics(
                    run_dir_for(outputs, task, approach, scale_name, seed, layout)
                )
                if metrics is None:
                    continue
                diffs = [] if expected is None else settings_differences(
                    metrics, expected(task, approach, seed)
                )  # fmt: skip
                if diffs:
                    cell.off_settings[seed] = diffs
                else:
                    cell.runs[seed] = metrics
            cells[approach, task] = cell
    return cells


def kendall_tau(x: Sequence[float], y: Sequence[float]) -> float:
    """Kendall's tau-b of two paired sequences: (concordant - discordant pairs) /
    sqrt((pairs - pairs tied in x) (pairs - pairs tied in y))."""
    if len(x) != len(y):
        raise ValueError(f"kendall_tau needs paired sequences, got lengths {len(x)} and {len(y)}")
    concordant = discordant = tied_x = tied_y = 0
    for i in range(len(x)):
        for j in range(i + 1, len(x)):
            sign = (x[i] > x[j]) - (x[i] < x[j]), (y[i] > y[j]) - (y[i] < y[j])
            tied_x += sign[0] == 0
            tied_y += sign[1] == 0
            if sign[0] * sign[1] > 0:
                concordant += 1
            elif sign[0] * sign[1] < 0:
                discordant += 1
    pairs = len(x) * (len(x) - 1) // 2
    denominator = math.sqrt((pairs - tied_x) * (pairs - tied_y))
    if denominator == 0:
        raise ValueError("kendall_tau is undefined when a sequence is constant (or too short)")
    return (concordant - discordant) / denominator


# ------------------------------------------------------------------------------------ text
def format_measured(cell: Cell) -> str:
    """``"0.613 ± 0.042 (3 seeds)"``, ``"0.600 ± 0.028 (2/3 seeds)"`` or ``"not run"``."""
    if not cell.runs:
        return "not run"
    asked = len(cell.seeds_asked)
    seeds = f"{cell.n} seeds" if cell.n == asked else f"{cell.n}/{asked} seeds"
    if cell.n == 1 and asked == 1:
        seeds = "1 seed"
    std = "n/a" if cell.std is None else f"{cell.std:.3f}"
    return f"{cell.mean:.3f} ± {std} ({seeds})"


def format_cell(cell: Cell) -> str:
    """The Markdown cell: measured success, the paper's, and (Wall) the mean Spearman."""
    parts = [format_measured(cell)]
    parts.append("paper " + ("n/a" if cell.paper is None else f"{cell.paper:.2f}"))
    if cell.task in WALL_TASKS and cell.runs:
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
    has_modes = bool(task_of(metrics.get("task", "wb")).layout_modes)
    return "random (all layouts, before modes)" if has_modes else "-"


def budget_rows(cells: dict[tuple[str, str], Cell], tasks: Sequence[str]) -> list[list[str]]:
    """One row per task with the budget its finished runs used (distinct values listed)."""
    rows = []
    for task in tasks:
        runs = [m for (_, t), cell in cells.items() if t == task for m in cell.runs.values()]
        if not runs:
            rows.append([_label(task), "0", *["-"] * 9])
            continue
        budgets = [m.get("budget", {}) for m in runs]
        total = [
            sum(v for v in m.get("seconds", {}).values() if isinstance(v, (int, float)))
            for m in runs
        ]
        rows.append(
            [
                _label(task),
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
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cores = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        cores = os.cpu_count() or 1
    try:
        from importlib.metadata import version

        torch_version = version("torch")
    except Exception:  # noqa: BLE001 - not installed: say so
        torch_version = "not installed"
    return (
        f"{platform.platform()}; {cpu}; {cores} CPU cores available; "
        f"Python {sys.version.split()[0]}; torch {torch_version}"
    )


def _md_table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return lines


def render_markdown(
    cells: dict[tuple[str, str], Cell],
    tasks: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    scale_name: str,
    machine: str | None = None,
    command: str | None = None,
) -> str:
    """Table 2 as Markdown: rows = approaches, columns = tasks, then the budget and the machine."""
    labels = [_label(t) for t in tasks]
    rows = [[a, *(format_cell(cells[a, t]) for t in tasks)] for a in approaches]
    done = sum(c.n for c in cells.values())
    asked = len(tasks) * len(approaches) * len(seeds)
    lines = [
        f"# Table 2: MPC success rate ({', '.join(labels)})",
        "",
        f"Scale `{scale_name}`, seeds {list(seeds)}: {done}/{asked} runs finished.",
        "",
        *_md_table(["Approach", *labels], rows),
        "",
        "Each cell: measured success rate, mean ± sample standard deviation over the finished seeds"
        " (n/a for a single seed), with the number of seeds; `paper`: the paper's Table 2;"
        " `Spearman` (WS, WB): mean Spearman correlation of -V(s, g) with the true shortest-path"
        ' distance (value quality). "not run": no finished run (no parseable metrics.json).'
        " Nothing is copied from the paper into the measured numbers.",
        "",
        *ordering_section(cells, tasks, approaches),
        *claims_section(cells, tasks),
        *off_settings_section(cells, approaches, tasks),
        "## Budget used (from the runs' metrics.json)",
        "",
        *_md_table(
            [
                "Task",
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
            budget_rows(cells, tasks),
        ),
        "",
        "## Machine",
        "",
        machine if machine is not None else machine_info(),
        "",
        f"Rendered {datetime.now(UTC).strftime('%Y-%m-%d %H:%M UTC')}"
        + (f" by `{command}`." if command else "."),
        "",
    ]
    return "\n".join(lines)


def ordering_section(
    cells: dict[tuple[str, str], Cell], tasks: Sequence[str], approaches: Sequence[str]
) -> list[str]:
    """Per task, Kendall's tau between the paper's ordering of the approaches and ours (over the
    approaches with both numbers); empty when no task has two such approaches."""
    rows = []
    for task in tasks:
        pairs = [
            (cells[a, task].paper, cells[a, task].mean)
            for a in approaches
            if cells[a, task].paper is not None and cells[a, task].mean is not None
        ]
        if len(pairs) < 2:
            continue
        try:
            paper, measured = zip(*pairs, strict=True)
            tau = f"{kendall_tau(paper, measured):+.2f}"
        except ValueError:  # one side constant
            tau = "undefined (constant)"
        rows.append([_label(task), str(len(pairs)), tau])
    if not rows:
        return []
    return [
        "## Ordering against the paper",
        "",
        *_md_table(["Task", "approaches with both numbers", "Kendall τ (paper vs measured)"], rows),
        "",
    ]


#: The paper's claims about Table 2 (its "Results" paragraph), as (claim, [(better, worse)]):
#: a claim holds in a column when every ``better`` approach's mean beats its ``worse`` one's.
#: A tuple of approaches stands for the best of them.
CLAIMS: tuple[tuple[str, tuple[tuple[Any, Any], ...]], ...] = (
    ("VF_quasi outperforms VF", (("VF_quasi", "VF"),)),
    (
        "the IQL approaches beat the intuitive and prediction-based ones (best vs best)",
        (
            (
                ("VF", "VF_pred", "VF_quasi", "VF_quasi_pred", "VF_VCReg", "VF_VCReg_pred"),
                ("Contrastive", "Regressive", "pred_VCReg", "pred_EMA"),
            ),
        ),
    ),
    (
        "L_pred on the encoder with L_VF is worse than L_VF alone",
        (("VF", "VF_pred"), ("VF_quasi", "VF_quasi_pred"), ("VF_VCReg", "VF_VCReg_pred")),
    ),
    ("VCReg with L_VF hurts planning", (("VF", "VF_VCReg"),)),
)


def _group_mean(cells: dict[tuple[str, str], Cell], names: Any, task: str):
    """(label, mean) of an approach, or of the best measured one of a tuple of approaches."""
    names = (names,) if isinstance(names, str) else names
    measured = [(cells[n, task].mean, n) for n in names if (n, task) in cells]
    measured = [(m, n) for m, n in measured if m is not None]
    if len(measured) < len(names):
        return None
    mean, name = max(measured)
    return (name if len(names) == 1 else f"best {name}"), mean


def claims_section(cells: dict[tuple[str, str], Cell], tasks: Sequence[str]) -> list[str]:
    """The paper's :data:`CLAIMS`, checked per column: holds / fails, with the numbers, or "not
    measured" while a compared cell has no finished run."""
    rows = []
    for claim, comparisons in CLAIMS:
        row = [claim]
        for task in tasks:
            evidence, verdicts = [], []
            for better, worse in comparisons:
                a, b = _group_mean(cells, better, task), _group_mean(cells, worse, task)
                if a is None or b is None:
                    verdicts.append(None)
                    continue
                verdicts.append(a[1] > b[1])
                evidence.append(
                    f"{a[0]} {a[1]:.2f} {'>' if a[1] > b[1] else '≤'} {b[0]} {b[1]:.2f}"
                )
            if None in verdicts:
                row.append("not measured")
            else:
                row.append(f"{'holds' if all(verdicts) else 'fails'}: {'; '.join(evidence)}")
        rows.append(row)
    labels = [_label(t) for t in tasks]
    return [
        "## The paper's claims, checked",
        "",
        *_md_table(["Claim", *labels], rows),
        "",
    ]


def off_settings_section(
    cells: dict[tuple[str, str], Cell], approaches: Sequence[str], tasks: Sequence[str]
) -> list[str]:
    """The finished runs left out of their cells because they were made at other settings."""
    lines = []
    for approach in approaches:
        for task in tasks:
            for seed, diffs in sorted(cells[approach, task].off_settings.items()):
                shown = "; ".join(diffs[:4]) + (
                    f"; … ({len(diffs)} in all)" if len(diffs) > 4 else ""
                )
                lines.append(f"- {approach} / {task} seed {seed}: {shown}")
    if not lines:
        return []
    return [
        "## Runs left out (not at the table's settings: `setting: run -> table`)",
        "",
        *lines,
        "",
    ]


# ------------------------------------------------------------------------------------ plot
def render_png(
    cells: dict[tuple[str, str], Cell],
    tasks: Sequence[str],
    approaches: Sequence[str],
    scale_name: str,
) -> bytes:
    """Bar chart (PNG bytes): measured mean ± std next to the paper's value, one panel per task."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        len(tasks),
        1,
        figsize=(max(8.0, 1.0 * len(approaches) + 2), 3.2 * len(tasks)),
        squeeze=False,
    )
    width = 0.38
    measured_label, paper_label = "measured (mean ± std over seeds)", "paper (Table 2)"
    for ax, task in zip(axes[:, 0], tasks, strict=True):
        xs = list(range(len(approaches)))
        for x, approach in zip(xs, approaches, strict=True):
            cell = cells[approach, task]
            if cell.runs:
                std = cell.std or 0.0
                ax.bar(x - width / 2, cell.mean, width, yerr=std, capsize=3, color="tab:blue")
                if cell.n < len(cell.seeds_asked):
                    ax.text(
                        x - width / 2,
                        min(cell.mean + std, 1.0) + 0.02,
                        f"{cell.n}/{len(cell.seeds_asked)}",
                        ha="center",
                        va="bottom",
                        fontsize=7,
                    )
            else:
                ax.text(
                    x - width / 2,
                    0.02,
                    "not run",
                    rotation=90,
                    ha="center",
                    va="bottom",
                    fontsize=7,
                    color="tab:red",
                )
            if cell.paper is not None:
                ax.bar(x + width / 2, cell.paper, width, color="0.75", edgecolor="0.4", hatch="//")
        ax.set_xticks(xs, approaches, rotation=30, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(approaches) - 0.4)
        ax.set_ylim(0, 1.12)
        ax.set_ylabel("success rate")
        ax.set_title(f"{_label(task)} (scale {scale_name})", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles = [
        matplotlib.patches.Patch(color="tab:blue", label=measured_label),
        matplotlib.patches.Patch(facecolor="0.75", edgecolor="0.4", hatch="//", label=paper_label),
    ]
    fig.legend(handles=handles, loc="upper center", ncol=2, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (3.2 * len(tasks))))  # room for the legend
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()


def write_table(
    outputs: str | os.PathLike,
    results: str | os.PathLike,
    tasks: Sequence[str],
    approaches: Sequence[str],
    seeds: Sequence[int],
    scale_name: str,
    command: str | None = None,
    layout: str | None = None,
    expected: ExpectedConfig | None = None,
) -> tuple[Path, Path, dict[tuple[str, str], Cell]]:
    """Render ``results/table2.md`` and ``results/table2.png`` from the runs under ``outputs``
    (with ``expected``: only runs at the table's settings, see :func:`collect`)."""
    cells = collect(outputs, tasks, approaches, seeds, scale_name, layout, expected)
    results = Path(results)
    md, png = results / "table2.md", results / "table2.png"
    text = render_markdown(cells, tasks, approaches, seeds, scale_name, command=command)
    atomic_write_bytes(md, text.encode())
    atomic_write_bytes(png, render_png(cells, tasks, approaches, scale_name))
    return md, png, cells
