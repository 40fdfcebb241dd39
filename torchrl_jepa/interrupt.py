"""Interruptions: SIGTERM (``timeout``, ``docker stop``, SLURM preemption) and SIGINT (Ctrl-C)
end a command with one line and exit code 143 / 130; training stops at the end of its current
step, after a checkpoint; worker processes end with the process that started them.

    with handle_signals():        # SIGINT/SIGTERM raise Interrupted (an exit code and a message)
        with at_step_boundaries():    # ... here they are only recorded: the loop checks pending()
            train()                   # after each step, checkpoints, then raises Interrupted

:class:`Interrupted` is a ``BaseException`` (as ``KeyboardInterrupt``): no ``except Exception``
swallows it, and ``finally`` blocks and context managers (locks, temporary files) run.
"""

from __future__ import annotations

import concurrent.futures as cf
import os
import shlex
import signal
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import NoReturn

SIGNALS = (signal.SIGINT, signal.SIGTERM)

_pending: int | None = None  # a signal recorded inside at_step_boundaries()
_deferring = 0  # depth of at_step_boundaries()
_stopping = False  # the checkpoint of an interruption is being written: later signals wait


class Interrupted(BaseException):
    """The process got ``signum`` (SIGINT or SIGTERM); exit with :attr:`exit_code`
    (128 + signum: 130, 143). ``detail`` says where it stopped; ``then`` what to do next."""

    def __init__(self, signum: int, detail: str = "", then: str = "") -> None:
        self.signum, self.exit_code = signum, 128 + signum
        self.detail, self.then = detail, then
        super().__init__(f"interrupted by {signal.Signals(signum).name}{detail}")


def _handler(signum: int, frame) -> None:
    global _pending
    if _stopping:  # writing the checkpoint that the first signal asked for
        return
    if _deferring and _pending is None:  # the loop stops after its current step
        _pending = signum
        return
    raise Interrupted(signum)  # anywhere else, or a second signal: at once


@contextmanager
def handle_signals() -> Iterator[None]:
    """SIGINT and SIGTERM raise :class:`Interrupted` inside (in the main thread; elsewhere,
    where signal handlers cannot be set, nothing changes)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _handler) for s in SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)


@contextmanager
def at_step_boundaries() -> Iterator[None]:
    """Inside, a first SIGINT/SIGTERM is recorded (:func:`pending`) for the loop to act on
    after its current step (a second one raises at once)."""
    global _deferring, _pending, _stopping
    _deferring += 1
    try:
        yield
        if _pending is not None:  # arrived after the loop's last check
            raise Interrupted(_pending)
    finally:
        _deferring -= 1
        if not _deferring:
            _pending, _stopping = None, False


def pending() -> int | None:
    """The signal recorded inside :func:`at_step_boundaries`, if any."""
    return _pending


def stop() -> None:
    """Called by the loop acting on :func:`pending`: further signals are ignored while it
    writes its checkpoint (then it raises :class:`Interrupted`)."""
    global _stopping
    _stopping = True


def command_line() -> str:
    """This process's command, as typed (``python -m pkg ...`` for a module)."""
    spec = getattr(sys.modules.get("__main__"), "__spec__", None)
    if spec is not None and spec.name:
        module = spec.name.removesuffix(".__main__")
        return shlex.join(["python", "-m", module, *sys.argv[1:]])
    return shlex.join(["python", *sys.argv])


def exit_interrupted(
    err: Interrupted, then: str = "re-run the same command to continue"
) -> NoReturn:
    """Print ``err`` as one line on stderr, with what to do next, and exit with its code."""
    print(f"{err}; {err.then or then}: {command_line()}", file=sys.stderr, flush=True)
    raise SystemExit(err.exit_code) from None


# ---- worker processes that end with their parent


def _parent_watch(parent: int) -> None:
    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)  # the parent is gone (this process was re-parented)


def die_with_parent(parent_pid: int) -> None:
    """Make this process (a worker) end when its parent ends, also by ``kill -9``: on Linux the
    kernel sends it SIGKILL (``PR_SET_PDEATHSIG``); everywhere a daemon thread exits when it is
    re-parented. The terminal's Ctrl-C (SIGINT to the whole process group) is ignored: the
    parent handles it and ends its workers (SIGTERM still ends a worker: the pool's own
    ``terminate`` sends it)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, int(signal.SIGKILL), 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    parent = os.getppid()
    if parent != parent_pid:  # e.g. a forkserver's child: the starter must still live
        try:
            os.kill(parent_pid, 0)
        except ProcessLookupError:
            os._exit(1)
        except PermissionError:
            pass
    threading.Thread(target=_parent_watch, args=(parent,), daemon=True).start()


def _kill_with_children(pid: int) -> None:
    """SIGKILL ``pid`` and the processes it started (Linux; e.g. a library's probe that would
    print a broken-pipe traceback once its parent is gone)."""
    children = []
    try:
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/children") as f:
                children += [int(c) for c in f.read().split()]
    except OSError:
        pass
    for p in (pid, *children):
        try:
            os.kill(p, signal.SIGKILL)
        except OSError:
            pass


@contextmanager
def worker_pool(workers: int, mp_context) -> Iterator[cf.ProcessPoolExecutor]:
    """A ``ProcessPoolExecutor`` whose workers end with this process (:func:`die_with_parent`)
    and, on an error or interruption inside, at once (their pending work is dropped)."""
    pool = cf.ProcessPoolExecutor(
        workers, mp_context=mp_context, initializer=die_with_parent, initargs=(os.getpid(),)
    )
    try:
        yield pool
    except BaseException:
        processes = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for process in processes:
            _kill_with_children(process.pid)
        for process in processes:
            process.join(5)
        raise
    pool.shutdown(wait=True)
