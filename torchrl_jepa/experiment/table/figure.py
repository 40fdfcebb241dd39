"""``table2.png``: measured success next to the paper's, one panel per column."""

from __future__ import annotations

import io

from torchrl_jepa.experiment.table.cells import Table
from torchrl_jepa.experiment.table.columns import column_label


def render_png(table: Table) -> bytes:
    """Bar chart (PNG bytes): measured mean ± std next to the paper's value, one panel per
    column (an extra column shows only the approaches asked in it)."""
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
    width = 0.38
    measured_label, paper_label = "measured (mean ± std over seeds)", "paper (Table 2)"
    for ax, column in zip(axes[:, 0], columns, strict=True):
        approaches = [a for a in table.approaches if (a, column) in table.cells]
        xs = list(range(len(approaches)))
        for x, approach in zip(xs, approaches, strict=True):
            cell = table.cells[approach, column]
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
        ax.set_title(f"{column_label(column)} (scale {table.scale_name})", fontsize=10)
        ax.grid(axis="y", alpha=0.3)
    handles = [
        matplotlib.patches.Patch(color="tab:blue", label=measured_label),
        matplotlib.patches.Patch(facecolor="0.75", edgecolor="0.4", hatch="//", label=paper_label),
    ]
    fig.legend(handles=handles, loc="upper center", ncol=2, fontsize=9, frameon=False)
    fig.tight_layout(rect=(0, 0, 1, 1 - 0.35 / (3.2 * len(columns))))  # room for the legend
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return buf.getvalue()
