"""Interruptions keep the work: SIGTERM / Ctrl-C during training checkpoint the step reached,
print one line naming the command that resumes, and exit with 143 / 130; a dataset generation
stops in one line; worker processes end with the process that started them, also after
``kill -9``."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import load_config, make_dataset
from torchrl_jepa.experiment.resolvers import register_config_resolvers

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "offline_vf_jepa.py"
ENV = {**os.environ, "MUJOCO_GL": "egl", "WANDB_MODE": "offline"}

register_config_resolvers()


def _start(command, out_dir: Path) -> subprocess.Popen:
    """``command`` in a session of its own (a terminal's Ctrl-C reaches its whole group)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(command, env=ENV, cwd=ROOT, start_new_session=True,
                            stdout=open(out_dir / "stdout", "w"),
                            stderr=open(out_dir / "stderr", "w"))  # fmt: skip


def _wait_for(condition, proc: subprocess.Popen, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert proc.poll() is None, f"exited with {proc.returncode} first"
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def _send(proc: subprocess.Popen, signum: int) -> None:
    if signum == signal.SIGINT:  # Ctrl-C: the terminal signals the foreground process group
        os.killpg(proc.pid, signum)
    else:  # timeout, docker stop: the process alone
        proc.send_signal(signum)


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("interrupt-data")
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose(config_name="offline_vf_jepa", overrides=["scale=smoke", f"data.root={root}"])
    make_dataset(load_config(cfg), progress=False)
    return root


@pytest.mark.parametrize("signum, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_an_interrupted_training_checkpoints_its_step_and_resumes_from_it(
    data_root, tmp_path, signum, code
):
    run_dir = tmp_path / "run"
    command = [sys.executable, str(RECIPE), "scale=smoke", "logger=none", "train.threads=1",
               "train.steps=20", "train.checkpoint_every=5", "eval.plots=false",
               f"data.root={data_root}", f"run_dir={run_dir}"]  # fmt: skip
    last = run_dir / "checkpoints" / "last.pt"
    proc = _start(command, tmp_path / "first")
    try:
        _wait_for(last.exists, proc)  # the periodic checkpoint of step 5: training runs
        time.sleep(0.3)  # into a step after it
        _send(proc, signum)
        assert proc.wait(timeout=60) == code
    finally:
        proc.kill()
    stderr = (tmp_path / "first" / "stderr").read_text()
    assert "Traceback" not in stderr, stderr
    message = stderr.strip().splitlines()[-1]
    assert stderr.count("interrupted by") == 1, stderr  # one line, and no other
    name = signal.Signals(signum).name
    assert message.startswith(f"interrupted by {name} at step "), message
    assert f"checkpoint {last}; re-run the same command to resume from it: python " in message
    assert message.endswith(" ".join(command[1:]))  # the command, as typed
    step = int(message.split(" at step ")[1].split("/")[0])
    state = torch.load(last, weights_only=False)["trainer"]
    reached = sum(state["phase_steps"][: state["phase_index"]]) + state["step_in_phase"]
    assert 5 < step < 40 and reached == step  # a checkpoint of the step reached, after step 5
    assert not (run_dir / ".lock").exists()

    again = subprocess.run(command, env=ENV, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stderr
    assert f"resuming from {last} at step {step}/40" in again.stdout
    assert (run_dir / "metrics.json").exists()


def _workers(parent: int) -> list[int]:
    """The multiprocessing workers that ``parent`` started."""
    found = []
    for proc in Path("/proc").iterdir():
        try:
            stat = (proc / "stat").read_text()
            cmdline = (proc / "cmdline").read_bytes()
        except (OSError, ValueError):
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == parent and b"spawn_main" in cmdline:
            found.append(int(proc.name))
    return found


def _ready(pid: int) -> bool:
    """A worker whose initializer ran (it ignores SIGINT: the parent handles Ctrl-C)."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    ignored = int(next(x for x in status.splitlines() if x.startswith("SigIgn:")).split()[1], 16)
    return bool(ignored >> (signal.SIGINT - 1) & 1)


def _running(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGINT])
def test_a_maze_generation_s_workers_end_with_it(tmp_path, signum):
    """The real generation pool (2 workers rendering Maze trajectories); kill -9 of the parent
    leaves no worker behind; Ctrl-C ends all in one line with exit code 130."""
    command = [sys.executable, "-m", "torchrl_jepa.data", "generate", "--task", "maze",
               "--num-trajectories", "200", "--workers", "2", "--out", str(tmp_path / "maze"),
               "--no-progress"]  # fmt: skip
    proc = _start(command, tmp_path / "out")
    workers = []
    try:
        _wait_for(lambda: len(_workers(proc.pid)) == 2, proc)
        workers = _workers(proc.pid)
        _wait_for(lambda: all(_ready(w) for w in workers), proc)
        _send(proc, signum)
        code = proc.wait(timeout=30)
        deadline = time.monotonic() + 5
        while any(_running(w) for w in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [w for w in workers if _running(w)], "workers outlived their parent"
    finally:
        proc.kill()
        for w in workers:
            if _running(w):
                os.kill(w, signal.SIGKILL)
    if signum == signal.SIGINT:
        stderr = (tmp_path / "out" / "stderr").read_text()
        assert code == 130 and "Traceback" not in stderr, stderr
        assert (
            stderr.strip()
            .splitlines()[-1]
            .startswith(
                "interrupted by SIGINT; re-run the same command to continue: python -m"
                " torchrl_jepa.data generate --task maze"
            )
        ), stderr
        assert not (tmp_path / "maze").exists()


def test_a_signal_outside_a_loop_raises_at_once_and_inside_waits_for_the_step():
    from torchrl_jepa import interrupt

    with interrupt.handle_signals():
        with pytest.raises(interrupt.Interrupted, match="interrupted by SIGTERM") as err:
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(5)
        assert err.value.exit_code == 143
        with pytest.raises(interrupt.Interrupted) as err:
            with interrupt.at_step_boundaries():
                os.kill(os.getpid(), signal.SIGINT)  # recorded: the step goes on
                assert interrupt.pending() == signal.SIGINT
                interrupt.stop()  # writing its checkpoint: a second signal waits
                os.kill(os.getpid(), signal.SIGTERM)
        assert err.value.exit_code == 130 and interrupt.pending() is None
        with pytest.raises(interrupt.Interrupted, match="SIGTERM"):  # a second one: at once
            with interrupt.at_step_boundaries():
                os.kill(os.getpid(), signal.SIGINT)
                os.kill(os.getpid(), signal.SIGTERM)
                time.sleep(5)
    assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL  # restored
