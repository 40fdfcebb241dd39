"""Shared fixtures: tiny Wall datasets generated once per test session."""

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "offline")

import pytest  # noqa: E402
import torch  # noqa: E402
from shards import select_shard  # noqa: E402  (tests/shards.py: --shard's balancing)

from torchrl_jepa.generate import generate_dataset  # noqa: E402

torch.set_num_threads(min(2, torch.get_num_threads()))

DURATIONS = Path(__file__).with_name("durations.json")  # seconds per test file, for --shard


def pytest_addoption(parser):
    parser.addoption(
        "--shard",
        metavar="I/N",
        default=None,
        help="run only the I-th (0-based) of N shards of whole test files, balanced by their"
        " seconds in tests/durations.json (tests/parallel.py runs all N at once)",
    )


def pytest_collection_modifyitems(config, items):
    spec = config.getoption("--shard")
    if spec is None:
        return
    files: dict[str, list] = {}
    for item in items:
        files.setdefault(Path(item.path).relative_to(config.rootpath).as_posix(), []).append(item)
    measured = json.loads(DURATIONS.read_text()) if DURATIONS.exists() else {}
    mine = select_shard({f: len(its) for f, its in files.items()}, spec, measured)
    config.hook.pytest_deselected(items=[i for f in files if f not in mine for i in files[f]])
    items[:] = [i for f in files if f in mine for i in files[f]]


@pytest.fixture(scope="session")
def tiny_ws(tmp_path_factory):
    """A 16-trajectory WS dataset (65 frames each) on disk."""
    return generate_dataset(
        "ws", tmp_path_factory.mktemp("data") / "ws", num_trajectories=16, seed=0, progress=False
    )


@pytest.fixture(scope="session")
def tiny_wb(tmp_path_factory):
    """A 16-trajectory WB dataset (65 frames each) on disk."""
    return generate_dataset(
        "wb", tmp_path_factory.mktemp("data") / "wb", num_trajectories=16, seed=1, progress=False
    )


@pytest.fixture
def window(tiny_ws):
    """One ``[4, 17]`` window batch from the tiny WS dataset."""
    rb = tiny_ws.replay_buffer(
        batch_size=4, slice_len=17, generator=torch.Generator().manual_seed(0)
    )
    return rb.sample()


@pytest.fixture
def one_thread():
    """Tiny tensors: on a shared 2-core machine a second intra-op thread only adds waits."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
