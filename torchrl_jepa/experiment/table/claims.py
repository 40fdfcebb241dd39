"""The table against the paper: the ordering of the approaches (Kendall's tau), the claims of
the paper's Results paragraph checked with the noise of 50-episode cells in mind, and what an
attribution ladder points at."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from torchrl_jepa.experiment.table.cells import APPROACH_ORDER, Cell
from torchrl_jepa.experiment.table.columns import column_label
from torchrl_jepa.experiment.table.run_files import LADDER_ROWS
from torchrl_jepa.metrics import two_proportion_z

#: |z| from which a difference of success rates counts as beyond noise (5 % two-sided)
Z_CRITICAL = 1.96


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


def ordering_rows(
    cells: dict[tuple[str, str], Cell], columns: Sequence[str], approaches: Sequence[str]
) -> list[list[str]]:
    """Per column with two approaches or more that have both numbers: ``[column, their number,
    Kendall's tau between the paper's ordering of them and ours]``."""
    rows = []
    for column in columns:
        pairs = [
            (cell.paper, cell.mean)
            for a in approaches
            if (cell := cells.get((a, column))) is not None
            and cell.paper is not None
            and cell.mean is not None
        ]
        if len(pairs) < 2:
            continue
        try:
            paper, measured = zip(*pairs, strict=True)
            tau = f"{kendall_tau(paper, measured):+.2f}"
        except ValueError:  # one side constant
            tau = "undefined (constant)"
        rows.append([column_label(column), str(len(pairs)), tau])
    return rows


#: The paper's claims about Table 2 (its "Results" paragraph), as (claim, [(better, worse)]):
#: a claim holds in a column when every ``better`` approach's mean beats its ``worse`` one's.
#: A tuple of approaches stands for the best of them.
CLAIMS: tuple[tuple[str, tuple[tuple[Any, Any], ...]], ...] = (
    (
        "VF_quasi is the best of the ten approaches",
        (("VF_quasi", tuple(a for a in APPROACH_ORDER if a != "VF_quasi")),),
    ),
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
    ("VCReg with L_VF hurts planning", (("VF", "VF_VCReg"), ("VF_pred", "VF_VCReg_pred"))),
)

#: The paper's claims across columns, as (claim, better column, worse column): checked per
#: approach measured in both.
COLUMN_CLAIMS: tuple[tuple[str, str, str], ...] = (
    ("the results on WB are better than on WS", "wb", "ws"),
)


def _group_best(cells: dict[tuple[str, str], Cell], names: Any, column: str):
    """(label, cell) of an approach, or of the best of a tuple of approaches (by mean); None
    while one of them is not measured (or not asked) in ``column``."""
    names = (names,) if isinstance(names, str) else names
    measured = [cell for n in names if (cell := cells.get((n, column))) is not None and cell.runs]
    if len(measured) < len(names):
        return None
    best = max(measured, key=lambda cell: cell.mean)
    return (best.approach if len(names) == 1 else f"best {best.approach}"), best


def pooled_z(better: Cell, worse: Cell) -> float | None:
    """Two-proportion z of two cells' success over their pooled episodes (None when a cell does
    not say how many episodes its runs had)."""
    a, b = better.pooled_counts, worse.pooled_counts
    return None if a is None or b is None else two_proportion_z(*a, *b)


def _beyond_noise(z: float | None) -> bool:
    return z is not None and abs(z) >= Z_CRITICAL


def _sign(x: float, y: float) -> int:
    """1 when ``x > y``, 0 when equal, -1 when ``x < y``."""
    return (x > y) - (x < y)


_SYMBOL = {1: ">", 0: "=", -1: "<"}


def _verdict(outcomes: list[tuple[int, bool]]) -> str:
    """ "holds" (every comparison goes the claim's way), "fails" (one goes against it) or "tied"
    (none against, some equal), then ", within noise" unless the noise cannot explain it: a
    claim holds beyond noise when every comparison is beyond noise, fails beyond noise when one
    comparison against it is; a tie is always within noise."""
    signs = [sign for sign, _ in outcomes]
    if all(sign > 0 for sign in signs):
        verdict, sure = "holds", all(beyond for _, beyond in outcomes)
    elif any(sign < 0 for sign in signs):
        verdict, sure = "fails", any(beyond for sign, beyond in outcomes if sign < 0)
    else:
        verdict, sure = "tied", False
    return verdict + ("" if sure else ", within noise")


def claim_rows(cells: dict[tuple[str, str], Cell], columns: Sequence[str]) -> list[list[str]]:
    """The paper's :data:`CLAIMS`, checked per column (``[claim, verdict per column]``): holds /
    fails / tied, "within noise" when the noise could explain it (:func:`_verdict`; |z| < 1.96,
    two-proportion z over the pooled episodes), with the numbers; "not measured" while a
    compared cell has no run."""
    rows = []
    for claim, comparisons in CLAIMS:
        row = [claim]
        for column in columns:
            evidence, outcomes = [], []
            for better, worse in comparisons:
                a, b = _group_best(cells, better, column), _group_best(cells, worse, column)
                if a is None or b is None:
                    outcomes.append(None)
                    continue
                sign, z = _sign(a[1].mean, b[1].mean), pooled_z(a[1], b[1])
                outcomes.append((sign, _beyond_noise(z)))  # sign 1: the claim's way, -1: against
                evidence.append(
                    f"{a[0]} {a[1].mean:.2f} {_SYMBOL[sign]} {b[0]} {b[1].mean:.2f}"
                    + ("" if z is None else f" (z {z:+.1f})")
                )
            if None in outcomes:
                row.append("not measured")
                continue
            row.append(f"{_verdict(outcomes)}: {'; '.join(evidence)}")
        rows.append(row)
    return rows


def column_claim_lines(cells: dict[tuple[str, str], Cell], columns: Sequence[str]) -> list[str]:
    """The :data:`COLUMN_CLAIMS` whose two columns are asked: for how many of the approaches
    measured in both the claim holds, and the numbers."""
    lines = []
    for claim, better, worse in COLUMN_CLAIMS:
        if better not in columns or worse not in columns:
            continue
        pairs = [
            (a, cells[a, better], cells[a, worse])
            for a, c in cells
            if c == better
            and (a, worse) in cells
            and cells[a, better].runs
            and cells[a, worse].runs
        ]
        if not pairs:
            lines.append(f"- {claim}: not measured (no approach has both columns yet)")
            continue
        held = [b.mean > w.mean for _, b, w in pairs]
        sure = sum(
            h and _beyond_noise(pooled_z(b, w)) for h, (_, b, w) in zip(held, pairs, strict=True)
        )
        numbers = "; ".join(
            f"{a} {b.mean:.2f} {_SYMBOL[_sign(b.mean, w.mean)]} {w.mean:.2f}" for a, b, w in pairs
        )
        lines.append(
            f"- {claim} ({column_label(better)} vs {column_label(worse)}): holds for"
            f" {sum(held)} of {len(pairs)} approaches, {sure} of them beyond noise ({numbers})"
        )
    return [*lines, ""] if lines else []


def _ladder_counts(row: dict[str, Any]) -> tuple[int, int]:
    episodes = int(row["episodes"])
    return round(float(row["success"]) * episodes), episodes


def ladder_verdict(ladder: dict[str, dict[str, Any]]) -> str:
    """What a ladder points at: the largest drop in success from one row to the next (from 1 to
    row (a) for the planner), with its two-proportion z; "no drop beyond noise" when no drop
    reaches |z| 1.96."""
    drops = []
    above = None  # the row above: None stands for a perfect planner (success 1 of as many)
    for letter, blame in LADDER_ROWS:
        k, n = _ladder_counts(ladder[letter])
        k_above, n_above = (n, n) if above is None else _ladder_counts(ladder[above])
        drops.append((k_above / n_above - k / n, two_proportion_z(k_above, n_above, k, n), blame))
        above = letter
    drop, z, blame = max(drops)
    if drop <= 0:
        return "no drop"
    if z < Z_CRITICAL:
        return f"no drop beyond noise (largest: {blame}, −{drop:.2f}, z {z:.1f})"
    return f"{blame} (−{drop:.2f}, z {z:.1f})"
