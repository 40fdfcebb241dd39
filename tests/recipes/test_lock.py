"""One holder per lock, whatever the timing: processes released together at a barrier race for
a fresh lock file, or for the lock file a killed holder left; exactly one of them gets it."""

import json
import multiprocessing as mp
import os
import socket
import subprocess
import sys
import time
import warnings

import pytest

from torchrl_jepa.experiment.lock import DirectoryBusy, DirectoryLock

CONTENDERS = 6

pytestmark = pytest.mark.skipif(
    "fork" not in mp.get_all_start_methods(), reason="forks the contenders (POSIX)"
)


def _contend(root, trials, start, hold, results):
    """Each trial: wait for the others, try the lock, report, hold it until all have tried."""
    warnings.simplefilter("ignore")  # the stale-lock warning of the winner
    for i in range(trials):
        lock = DirectoryLock(root / str(i) / ".lock", f"trial {i}")
        start.wait()
        try:
            lock.acquire()
            got, why = True, ""
        except DirectoryBusy as err:
            got, why = False, str(err)
        except Exception as err:  # noqa: BLE001 - reported to the test
            got, why = None, repr(err)
        results.put((i, os.getpid(), got, why))
        hold.wait()
        lock.release()
    results.put(None)


def _race(root, trials):
    """``{trial: [(pid, got, why) of each contender]}``."""
    ctx = mp.get_context("fork")
    start, hold, results = ctx.Barrier(CONTENDERS), ctx.Barrier(CONTENDERS), ctx.Queue()
    procs = [
        ctx.Process(target=_contend, args=(root, trials, start, hold, results))
        for _ in range(CONTENDERS)
    ]
    for p in procs:
        p.start()
    outcome, finished = {i: [] for i in range(trials)}, 0
    try:
        while finished < CONTENDERS:
            item = results.get(timeout=60)
            if item is None:
                finished += 1
            else:
                outcome[item[0]].append(item[1:])
    finally:
        for p in procs:
            p.join(timeout=10)
            if p.is_alive():
                p.kill()
    return outcome


def _check_one_holder(outcome):
    errors = [why for tries in outcome.values() for _, got, why in tries if got is None]
    assert not errors, errors[:3]
    holders = {i: [pid for pid, got, _ in tries if got] for i, tries in outcome.items()}
    bad = {i: len(h) for i, h in holders.items() if len(h) != 1}
    assert not bad, f"{len(bad)} of {len(outcome)} trials had {sorted(set(bad.values()))} holders"
    for i, tries in outcome.items():  # the others are told who holds it
        for _, got, why in tries:
            if not got:
                assert f"in use by process {holders[i][0]} on" in why, why


def test_processes_starting_together_give_one_holder(tmp_path):
    trials = 200
    for i in range(trials):
        (tmp_path / str(i)).mkdir()
    _check_one_holder(_race(tmp_path, trials))


def test_of_the_processes_finding_a_dead_holder_s_lock_exactly_one_takes_it(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    stale = {"host": socket.gethostname(), "pid": int(dead), "since": 0.0}
    trials = 200
    for i in range(trials):
        (tmp_path / str(i)).mkdir()
        (tmp_path / str(i) / ".lock").write_text(json.dumps(stale))
    _check_one_holder(_race(tmp_path, trials))


def _hold(path, locked):
    DirectoryLock(path, "x").acquire()
    locked.set()
    time.sleep(600)


def test_a_killed_holder_s_lock_is_taken_with_a_warning_naming_it(tmp_path):
    ctx = mp.get_context("fork")
    locked = ctx.Event()
    holder = ctx.Process(target=_hold, args=(tmp_path / ".lock", locked))
    holder.start()
    try:
        assert locked.wait(30)
        with pytest.raises(DirectoryBusy, match=rf"in use by process {holder.pid} on .*released"):
            DirectoryLock(tmp_path / ".lock", "x").acquire()
    finally:
        holder.kill()  # SIGKILL: the lock file stays, naming it
        holder.join()
    lock = DirectoryLock(tmp_path / ".lock", "x")
    with pytest.warns(UserWarning, match=rf"stale lock .* of process {holder.pid} on"):
        lock.acquire()
    assert json.loads((tmp_path / ".lock").read_text())["pid"] == os.getpid()
    lock.release()
    assert not (tmp_path / ".lock").exists()


def test_on_a_file_system_without_flock_the_pid_in_the_lock_file_guards_it(tmp_path, monkeypatch):
    import errno
    import types

    from torchrl_jepa.experiment import lock as lock_module

    def no_flock(fd, op):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(lock_module, "fcntl", types.SimpleNamespace(flock=no_flock, LOCK_EX=2,
                                                                    LOCK_NB=4))  # fmt: skip
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()  # fmt: skip
    (tmp_path / ".lock").write_text(json.dumps({"host": socket.gethostname(), "pid": int(dead)}))
    lock = DirectoryLock(tmp_path / ".lock", "x")
    with pytest.warns(UserWarning, match=rf"stale lock .* of process {dead} on"):
        lock.acquire()
    assert json.loads((tmp_path / ".lock").read_text())["pid"] == os.getpid()
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / ".lock").write_text(
        json.dumps({"host": socket.gethostname(), "pid": os.getppid()})
    )
    with pytest.raises(DirectoryBusy, match=rf"process {os.getppid()} .* delete"):
        DirectoryLock(tmp_path / "other" / ".lock", "x").acquire()
    lock.release()
    assert not (tmp_path / ".lock").exists()


def _hold_and_fork(path, started):
    DirectoryLock(path, "x").acquire()
    child = mp.get_context("fork").Process(target=time.sleep, args=(600,))
    child.start()
    started.put(child.pid)
    time.sleep(600)


def test_a_forked_child_does_not_keep_its_parent_s_lock(tmp_path):
    ctx = mp.get_context("fork")
    started = ctx.Queue()
    holder = ctx.Process(target=_hold_and_fork, args=(tmp_path / ".lock", started))
    holder.start()
    child = started.get(timeout=30)
    try:
        holder.kill()
        holder.join()
        lock = DirectoryLock(tmp_path / ".lock", "x")
        with pytest.warns(UserWarning, match=f"process {holder.pid}"):
            lock.acquire()  # the child, still running, holds no lock
        lock.release()
    finally:
        os.kill(child, 9)
