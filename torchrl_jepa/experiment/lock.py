"""One writer per directory: a lock file holding the writer's host and PID."""

from __future__ import annotations

import atexit
import json
import os
import socket
import time
import warnings
from pathlib import Path
from typing import Any


class DirectoryBusy(RuntimeError):
    """Another live process holds the lock."""


class DirectoryLock:
    """``path`` (a lock file, e.g. ``RUN_DIR/.lock``) created exclusively with this process's
    host and PID, removed by :meth:`release` or at exit.

    A lock of this same process is taken over (a second handle on one directory in one
    process); one whose process is gone (same host, PID not running) is removed with a warning;
    one of a live process raises :class:`DirectoryBusy` naming it. Another host's lock is
    assumed live.
    """

    def __init__(self, path: str | os.PathLike, what: str) -> None:
        self.path, self.what = Path(path), what
        self.me = {"host": socket.gethostname(), "pid": os.getpid(), "since": time.time()}
        self.held = False

    def acquire(self) -> None:
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                holder = self.holder()
                if self._mine(holder):
                    break
                if not _alive(holder):
                    warnings.warn(
                        f"removing the stale lock {self.path} of process {holder.get('pid')} on"
                        f" {holder.get('host')} (it is gone)",
                        stacklevel=4,
                    )
                    self.path.unlink(missing_ok=True)
                    continue
                raise DirectoryBusy(
                    f"{self.what} is in use by process {holder.get('pid')} on"
                    f" {holder.get('host')} (since {time.ctime(holder.get('since', 0))}); wait"
                    " for it to finish, or pass run_dir=<another directory>. If that process is"
                    f" gone, delete {self.path}"
                ) from None
            with os.fdopen(fd, "w") as f:
                json.dump(self.me, f)
            break
        self.held = True
        atexit.register(self.release)

    def holder(self) -> dict[str, Any]:
        """The lock file's ``{"host", "pid", "since"}`` (``{}`` if unreadable: a writer killed
        between creating and filling it)."""
        try:
            holder = json.loads(self.path.read_text())
            return holder if isinstance(holder, dict) else {}
        except (OSError, ValueError):
            return {}

    def release(self) -> None:
        if self.held:
            if self._mine(self.holder()):
                self.path.unlink(missing_ok=True)
            self.held = False
            atexit.unregister(self.release)

    def _mine(self, holder: dict[str, Any]) -> bool:
        return holder.get("host") == self.me["host"] and holder.get("pid") == self.me["pid"]


def _alive(holder: dict[str, Any]) -> bool:
    """Whether a lock's holder may still run."""
    pid = holder.get("pid")
    if not isinstance(pid, int):
        return False
    if holder.get("host") != socket.gethostname():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
