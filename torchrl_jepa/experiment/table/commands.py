"""The command lines reproduce_table.py launches: hydra override values, launcher overrides,
threads per run and their environment, and the check that ``extra`` overrides leave the table's
own keys alone."""

from __future__ import annotations

import shlex
from collections.abc import Sequence
from typing import Any

# keys the table's own options set on every run: not allowed in `extra`
RESERVED = (
    "task",
    "approach",
    "seed",
    "scale",
    "run_dir",
    "scale_name",
    "logger",
    "train.threads",
    "hydra.sweep.dir",
    "hydra.sweep.subdir",
    "hydra/launcher",
    "hydra.launcher",
    "task.layout",
)

_SAFE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789_-./+:@${}%")


def override_value(value: Any) -> str:
    """A value in hydra's override grammar (strings with special characters single-quoted)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(override_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ",".join(f"{k}:{override_value(v)}" for k, v in value.items()) + "}"
    text = str(value)
    if text and set(text) <= _SAFE:
        return text
    return "'" + text.replace("\\", "\\\\").replace("'", "\\'") + "'"


def launcher_overrides(launcher: dict[str, Any]) -> list[str]:
    """``hydra/launcher=<plugin>`` and ``hydra.launcher.<key>=<value>`` (None values skipped)."""
    if not launcher.get("plugin"):
        return []
    out = [f"hydra/launcher={launcher['plugin']}"]
    for key, value in (launcher.get("params") or {}).items():
        if value is not None:
            out.append(f"hydra.launcher.{key}={override_value(value)}")
    return out


def threads_for(
    launcher: dict[str, Any], jobs: int, threads_per_job: int | None, cores: int
) -> int:
    """train.threads of each run: ``threads_per_job``, else the launcher's, else from the cores."""
    if threads_per_job is not None:
        return max(1, int(threads_per_job))
    if launcher.get("threads") is not None:
        return max(1, int(launcher["threads"]))
    if launcher.get("plugin") == "joblib":
        return max(1, cores // max(1, jobs))
    return max(1, cores)


def check_extra(extra: Sequence[str], what: str = "extra") -> None:
    """Refuse an override of a key the table sets itself (``what`` names where it came from)."""
    for override in extra:
        key = str(override).split("=", 1)[0].lstrip("+~")
        if any(key == r or key.startswith(r + ".") for r in RESERVED):
            raise ValueError(
                f"{what}={override!r} sets {key!r}, which reproduce_table sets itself: use its"
                " options (tasks, e.g. [wb-random] for a layout mode, approaches, seeds, scale,"
                " outputs, logger, threads_per_job, launcher, jobs) instead"
            )


def thread_env(threads: int) -> dict[str, str]:
    return {"OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads)}


def shell_line(command: Sequence[str], env: dict[str, str]) -> str:
    """The command as one copy-pastable shell line, with its environment variables."""
    return " ".join([*(f"{k}={v}" for k, v in env.items()), shlex.join(command)])
