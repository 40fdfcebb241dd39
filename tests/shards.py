"""The suite's shards (``--shard I/N`` of ``tests/conftest.py``): whole test files into N groups of
about equal measured seconds (``tests/durations.json``), so that ``tests/parallel.py`` runs one
pytest process per core."""

from __future__ import annotations

import pytest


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
