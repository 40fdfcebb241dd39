"""Which code wrote a result file: the package version and, in a git checkout, the commit.

A run's ``metrics.json`` and the diagnosis files written later from its checkpoint
(``diagnose_planning.py``, ``measure_prediction.py``) carry ``code_version()``, so two files of
one run directory computed by different versions of the code can be told apart.
"""

from __future__ import annotations

import functools
import subprocess
from importlib import metadata
from pathlib import Path
from typing import Any

__all__ = ["checkout_version", "code_version"]

#: the folders whose uncommitted changes make a checkout "dirty" (what computes results)
CODE_FOLDERS = ("torchrl_jepa", "recipes")


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(
            ["git", "-C", str(root), *args], capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


@functools.cache
def code_version() -> dict[str, Any]:
    """``{"package": "0.1.0", "commit": "<40 hex>" | None, "dirty": bool | None}``.

    ``commit`` is the checkout's ``HEAD`` when the package is imported from a git work tree
    (``None`` for an installed wheel or without git); ``dirty`` says whether ``torchrl_jepa/``
    or ``recipes/`` have uncommitted changes to tracked files (``None`` without a commit).
    Computed once per process.
    """
    return checkout_version(Path(__file__).resolve().parents[2])


def checkout_version(root: Path) -> dict[str, Any]:
    """:func:`code_version` of the code under ``root`` (the folder holding ``torchrl_jepa/``)."""
    try:
        package = metadata.version("torchrl-jepa")
    except metadata.PackageNotFoundError:
        package = None
    commit = _git(root, "rev-parse", "--verify", "HEAD") if (root / ".git").exists() else None
    dirty = None
    if commit is not None:
        status = _git(root, "status", "--porcelain", "--untracked-files=no", "--", *CODE_FOLDERS)
        dirty = None if status is None else bool(status)
    return {"package": package, "commit": commit, "dirty": dirty}
