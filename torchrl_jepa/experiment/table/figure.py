"""``table2.png``: measured success next to the paper's, one panel per column: the mean over
seeds, the pooled 95 % interval, each seed's rate, and the paper's number."""

from __future__ import annotations

import io

from torchrl_jepa.experiment.table.cells import Cell, Table
from torchrl_jepa.experiment.table.columns import column_label

MEASURED_LABEL = "measured: mean over seeds, pooled 95 % interval, each seed (dots)"
PAPER_LABEL = "paper (Table 2)"
WIDTH = 0.38  # of each bar; the measured one left of x, the paper's right of it


def _measured(ax, x: float, cell: Cell) -> None:
    """The measured bar of one cell at ``x``: the mean over its seeds, the 95 % interval of its
    seeds' episodes pooled, a dot per seed, and ``n/asked`` when seeds are missing."""
    interval = cell.pooled_interval
    yerr = None
    # clipped at 0: seeds of unequal episode counts move the mean off the pooled rate
    if interval is not None:
        yerr = [[max(cell.mean - interval[0], 0.0)], [max(interval[1] - cell.mean, 0.0)]]
    ax.bar(x, cell.mean, WIDTH, yerr=yerr, capsize=3, color="tab:blue", ecolor="0.15")
    seeds = cell.success
    if len(seeds) > 1:
        offsets = [WIDTH * 0.5 * (i / (len(seeds) - 1) - 0.5) for i in range(len(seeds))]
        ax.scatter([x + o for o in offsets], seeds, s=9, color="black", zorder=3)
    if cell.n < len(cell.seeds_asked):
        top = interval[1] if interval is not None else cell.mean
        ax.text(x, min(top, 1.0) + 0.02, f"{cell.n}/{len(cell.seeds_asked)}", ha="center",
                va="bottom", fontsize=7)  # fmt: skip


def render_png(table: Table) -> bytes:
    """Bar chart (PNG bytes): the measured cells (:func:`_measured`) next to the paper's
    values, one panel per column (an extra column shows only the approaches asked in it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.patches
    import matplotlib.pyplot as plt

    columns = table.columns
    fig, axes = plt.subplots(
        len(columns),
        1,
        figsize=(max(8.0, 1.0 * len(table.approaches) + 2), 3.2 * len(columns)),
        squeeze=False,
    )
    for ax, column in zip(axes[:, 0], columns, strict=True):
        approaches = [a for a in table.approaches if (a, column) in table.cells]
        xs = list(range(len(approaches)))
        for x, approach in zip(xs, approaches, strict=True):
            cell = table.cells[approach, column]
            if cell.runs:
                _measured(ax, x - WIDTH / 2, cell)
            else:
                ax.text(x - WIDTH / 2, 0.02, "not run", rotation=90, ha="center", va="bottom",
                        fontsize=7, color="tab:red")  # fmt: skip
            if cell.paper is not None:
                ax.bar(x + WIDTH / 2, cell.paper, WIDTH, color="0.75", edgecolor="0.4", hatch="//")
        ax.set_xticks(xs, approaches, rotation=30, ha="right", fontsize=8)
        ax.set_xlim(-0.6, len(approaches) - 0.4)
        ax.set_ylim(0, 1.12)
        ax.set_ylabel("success rate")
        ax.set_title(f"{column_label(column)} (scale {table.scale_name})", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles = [
        matplotlib.patches.Patch(color="tab:blue", label=MEASURED_LABEL),
        matplotlib.patches.Patch(facecolor="0.75", edgecolor="0.4", hatch="//", label=PAPER_LABEL),
    ]
    fig.legend(handles=handles, loc="upper center", ncol=2, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (3.2 * len(columns))))  # room for the legend
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()
