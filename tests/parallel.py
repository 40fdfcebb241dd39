"""The test suite on every core: ``N`` pytest processes at once, each a shard of whole test files
(``--shard I/N`` of ``tests/conftest.py``, balanced by ``tests/durations.json``), one intra-op
thread each, so that two cores run two tests instead of one test waiting on a second thread.

    python tests/parallel.py [PYTEST ARGS...]      # what `make test` runs
    TEST_SHARDS=1 python tests/parallel.py         # one process: plain pytest
    TEST_DURATIONS=1 python tests/parallel.py      # then rewrite tests/durations.json

Shard 0 prints as it runs; the others' reports follow when they end. The exit status is the
first failing shard's (a shard that collected nothing counts as passed).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import xml.etree.ElementTree as ET
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
NO_TESTS = 5  # pytest's exit status when nothing was collected


def shard_count() -> int:
    value = os.environ.get("TEST_SHARDS", str(min(2, os.cpu_count() or 1)))
    if not value.isdigit() or int(value) < 1:
        raise SystemExit(f"TEST_SHARDS must be a positive integer, got {value!r}")
    return int(value)


def file_seconds(reports: list[Path]) -> dict[str, float]:
    """Seconds per test file (``tests/...py``) from pytest's JUnit XML reports."""
    seconds: dict[str, float] = defaultdict(float)
    for report in reports:
        for case in ET.parse(report).iter("testcase"):
            module = case.get("classname", "").split(".")
            # classname is the dotted module path (plus the class of a test method)
            for end in range(len(module), 0, -1):
                path = Path(*module[:end]).with_suffix(".py")
                if (ROOT / path).exists():
                    seconds[path.as_posix()] += float(case.get("time", 0.0))
                    break
    return {name: round(s, 1) for name, s in sorted(seconds.items())}


def main(argv: list[str]) -> int:
    count = shard_count()
    if count == 1:
        return subprocess.call([sys.executable, "-m", "pytest", *argv], cwd=ROOT)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    with tempfile.TemporaryDirectory() as tmp:
        reports = [Path(tmp) / f"shard-{i}.xml" for i in range(count)]
        # shard 0 prints as it runs, the others into a log each
        logs = [None] + [open(Path(tmp) / f"shard-{i}.log", "w+") for i in range(1, count)]
        procs = [
            subprocess.Popen(
                [
                    sys.executable,
                    "-m",
                    "pytest",
                    f"--shard={i}/{count}",
                    f"--junitxml={reports[i]}",
                    *argv,
                ],
                cwd=ROOT,
                env=env,
                stdout=logs[i],
                stderr=subprocess.STDOUT,
            )
            for i in range(count)
        ]
        try:
            codes = [p.wait() for p in procs]
        except KeyboardInterrupt:
            for p in procs:
                p.terminate()
            raise
        for i in range(1, count):
            logs[i].seek(0)
            print(f"\n===== shard {i}/{count} (exit status {codes[i]}) =====", flush=True)
            print(logs[i].read(), end="", flush=True)
            logs[i].close()
        if os.environ.get("TEST_DURATIONS") and all(c == 0 for c in codes):
            durations = file_seconds([r for r in reports if r.exists()])
            (ROOT / "tests" / "durations.json").write_text(json.dumps(durations, indent=1) + "\n")
    failed = [c for c in codes if c not in (0, NO_TESTS)]
    if not failed and all(c == NO_TESTS for c in codes):
        return NO_TESTS
    return failed[0] if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
