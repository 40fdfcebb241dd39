"""What a finished run directory holds for the table: its metrics and its attribution ladder."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any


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


#: The attribution ladder's rows (``recipes/diagnose_planning.py``), in order: what each one
#: replaces by the truth and so what a drop from the row above it points at.
LADDER_ROWS: tuple[tuple[str, str], ...] = (
    ("(a)", "the planner at this budget"),  # true dynamics + true shortest-path cost
    ("(b)", "the discount's saturation"),  # + the optimal value of the run's γ
    ("(c)", "the learned distance"),  # + the learned distance (V = -d)
    ("(d)", "the learned predictor"),  # the run's own loop
)


def ladder_rows(
    run_dir: str | os.PathLike, name: str = "ladder"
) -> dict[str, dict[str, Any]] | None:
    """``{"(a)": row, ...}``: the rows of the run's ``diagnosis/<name>.json`` by letter (each
    letter's first row: the one at the run's own planner budget), only the letters it has
    (``--rows c`` writes only ``(c)``); None when the file is missing or malformed."""
    try:
        rows = json.loads((Path(run_dir) / "diagnosis" / f"{name}.json").read_text())["rows"]
        by_letter = {}
        for row in rows:
            letter = str(row["row"]).split(" ", 1)[0]
            episodes = row.get("episodes")
            if not isinstance(row.get("success"), (int, float)) or not (
                isinstance(episodes, int) and not isinstance(episodes, bool) and episodes > 0
            ):
                return None
            by_letter.setdefault(letter, row)
    except (OSError, ValueError, KeyError, TypeError):
        return None
    return by_letter


def load_ladder(run_dir: str | os.PathLike) -> dict[str, dict[str, Any]] | None:
    """``{"(a)": row, ..., "(d)": row}`` of the run's ``diagnosis/ladder.json`` (see
    :func:`ladder_rows`), or None when the run has no complete ladder."""
    by_letter = ladder_rows(run_dir)
    if by_letter is None or any(letter not in by_letter for letter, _ in LADDER_ROWS):
        return None
    return {letter: by_letter[letter] for letter, _ in LADDER_ROWS}


def finished(run_dir: str | os.PathLike) -> bool:
    """True when ``run_dir/metrics.json`` is present and parseable (the run is done)."""
    return load_metrics(run_dir) is not None
