"""Shared fixtures: tiny Wall datasets generated once per test session."""

import json
import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("WANDB_MODE", "offline")

import pytest  # noqa: E402
import torch  # noqa: E402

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


def shard_files(weights: dict[str, float], count: int) -> list[list[str]]:
    """Whole files into ``count`` shards of about equal total weight (longest first, each to the
    lightest shard so far); deterministic for the same weights."""
    shards: list[list[str]] = [[] for _ in range(count)]
    load = [0.0] * count
    for name in sorted(weights, key=lambda n: (-weights[n], n)):
        lightest = load.index(min(load))
        shards[lightest].append(name)
        load[lightest] += weights[name]
    return shards


def select_shard(files: dict[str, int], spec: str, measured: dict[str, float]) -> list[str]:
    """The files of shard ``spec`` (``"I/N"``) among ``files`` (name -> its number of tests),
    balanced by the ``measured`` seconds; a file not measured yet weighs as its tests at the
    measured files' mean seconds per test."""
    index, _, count = spec.partition("/")
    if not (index.isdigit() and count.isdigit() and int(index) < int(count)):
        raise pytest.UsageError(f"--shard must be I/N with 0 <= I < N, got {spec!r}")
    known = [f for f in measured if f in files]
    per_test = sum(measured[f] for f in known) / max(1, sum(files[f] for f in known)) or 1.0
    weights = {f: measured.get(f, n * per_test) for f, n in files.items()}
    return shard_files(weights, int(count))[int(index)]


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
