"""One writer per directory: a lock file, locked with ``flock`` while its writer lives, holding
the writer's host and PID (for the message that names it)."""

from __future__ import annotations

import atexit
import errno
import json
import os
import socket
import time
import warnings
from pathlib import Path
from typing import Any

try:
    import fcntl
except ImportError:  # not POSIX: the lock file's PID alone guards it
    fcntl = None

# lock files this process holds with flock: absolute path -> (descriptor, the handle owning it)
_HELD: dict[str, tuple[int, DirectoryLock]] = {}
# a file system without flock (some network file systems): the PID in the lock file guards it
_NO_FLOCK = (errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL)


def _forget_held_in_child() -> None:
    """A forked child closes its copies of the lock descriptors (closing, unlike unlocking,
    leaves the parent's locks held), so that it never keeps them alive after its parent."""
    for fd, _ in _HELD.values():
        try:
            os.close(fd)
        except OSError:
            pass
    _HELD.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_held_in_child)


class DirectoryBusy(RuntimeError):
    """Another live process holds the lock."""


class DirectoryLock:
    """``path`` (a lock file, e.g. ``RUN_DIR/.lock``) held by this process until
    :meth:`release` or exit, with this process's host and PID written into it.

    The lock is an exclusive ``flock`` on the file: the kernel gives it to one process at a
    time and releases it when that process ends, however it ends (``kill -9`` included), so a
    lock is never taken for stale while its holder lives, and of the processes that find a
    killed holder's lock file exactly one takes it (with a warning naming the dead holder). A
    live holder's lock raises :class:`DirectoryBusy` naming it. A second handle on the same lock
    file in this process takes the lock over. A lock file naming another host is assumed live
    (network file systems do not all share flock between hosts). Where flock is unavailable
    (not POSIX, or a file system without it), the lock file is created exclusively and one
    whose process is gone (same host, PID not running) is removed with a warning.
    """

    def __init__(self, path: str | os.PathLike, what: str) -> None:
        self.path, self.what = Path(path), what
        self.me = {"host": socket.gethostname(), "pid": os.getpid(), "since": time.time()}
        self.held = False
        self._by_pid = False  # held without flock (see the class doc)

    def acquire(self) -> None:
        key = os.path.abspath(self.path)
        if key in _HELD:  # a second handle on this lock in this process: it takes it over
            _HELD[key] = (_HELD[key][0], self)
        elif fcntl is None or not self._acquire_flock(key):
            self._acquire_by_pid()
            self._by_pid = True
        self.held = True
        atexit.register(self.release)

    def _acquire_flock(self, key: str) -> bool:
        """Take the flock on the lock file (False: the file system has no flock)."""
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise self._busy(self._live_holder(), delete_hint=False) from None
            except OSError as err:
                os.close(fd)
                if err.errno in _NO_FLOCK:
                    return False
                raise
            try:  # a releasing holder removes the file: locked after that, fd is not the lock
                current = os.stat(self.path)
                here = os.fstat(fd)
                if (current.st_dev, current.st_ino) == (here.st_dev, here.st_ino):
                    break
            except FileNotFoundError:
                pass
            os.close(fd)
        try:
            previous = _parse(os.pread(fd, 1 << 16, 0))
            if previous and previous.get("host") != self.me["host"]:
                raise self._busy(previous, delete_hint=True)  # another host's: assumed live
            if previous and not self._mine(previous):
                warnings.warn(
                    f"removing the stale lock {self.path} of process {previous.get('pid')} on"
                    f" {previous.get('host')} (it is gone)",
                    stacklevel=4,
                )
            data = json.dumps(self.me).encode()
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
        except BaseException:
            os.close(fd)
            raise
        _HELD[key] = (fd, self)
        return True

    def _acquire_by_pid(self) -> None:
        """Without flock: create the lock file exclusively, removing one of a dead process."""
        for _ in range(3):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
            except FileExistsError:
                holder = self.holder()
                if self._mine(holder):
                    return
                if not _alive(holder):
                    warnings.warn(
                        f"removing the stale lock {self.path} of process {holder.get('pid')} on"
                        f" {holder.get('host')} (it is gone)",
                        stacklevel=5,
                    )
                    self.path.unlink(missing_ok=True)
                    continue
                raise self._busy(holder, delete_hint=True) from None
            with os.fdopen(fd, "w") as f:
                json.dump(self.me, f)
            return

    def _live_holder(self, wait_s: float = 1.0) -> dict[str, Any]:
        """The holder named in a lock file that is locked: its new holder may not have written
        itself into it yet (the file is empty, or still names the dead holder before it)."""
        deadline = time.monotonic() + wait_s
        while True:
            holder = self.holder()
            if _alive(holder) or time.monotonic() > deadline:
                return holder
            time.sleep(0.01)

    def _busy(self, holder: dict[str, Any], delete_hint: bool) -> DirectoryBusy:
        who = (
            f"process {holder.get('pid')} on {holder.get('host')} (since"
            f" {time.ctime(holder.get('since', 0))})"
            if holder
            else "another process"
        )
        hint = (
            f" If that process is gone, delete {self.path}"
            if delete_hint
            else " The lock is released when that process ends."
        )
        return DirectoryBusy(
            f"{self.what} is in use by {who}; wait for it to finish, or pass"
            f" run_dir=<another directory>.{hint}"
        )

    def holder(self) -> dict[str, Any]:
        """The lock file's ``{"host", "pid", "since"}`` (``{}`` if unreadable: a writer killed
        between creating and filling it)."""
        try:
            return _parse(self.path.read_bytes())
        except OSError:
            return {}

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        atexit.unregister(self.release)
        key = os.path.abspath(self.path)
        if key in _HELD:
            fd, owner = _HELD[key]
            if owner is not self:  # taken over by another handle of this process
                return
            del _HELD[key]
            try:  # removed while still locked, so that no one locks the removed file after
                current, here = os.stat(self.path), os.fstat(fd)
                if (current.st_dev, current.st_ino) == (here.st_dev, here.st_ino):
                    self.path.unlink()
            except FileNotFoundError:
                pass
            finally:
                os.close(fd)
        elif self._by_pid and self.me["pid"] == os.getpid() and self._mine(self.holder()):
            self.path.unlink(missing_ok=True)  # (not in a forked child)

    def _mine(self, holder: dict[str, Any]) -> bool:
        return holder.get("host") == self.me["host"] and holder.get("pid") == self.me["pid"]


def _parse(text: bytes) -> dict[str, Any]:
    try:
        holder = json.loads(text)
    except ValueError:
        return {}
    return holder if isinstance(holder, dict) else {}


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
