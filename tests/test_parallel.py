"""The suite's shards (``--shard I/N`` of conftest.py, run at once by tests/parallel.py): whole
files, every collected test in exactly one shard, balanced by the files' measured seconds."""

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
import parallel  # noqa: E402
from shards import select_shard, shard_files  # noqa: E402


def test_shards_split_whole_files_by_their_seconds():
    weights = {"a.py": 10.0, "b.py": 6.0, "c.py": 5.0, "d.py": 1.0}
    shards = shard_files(weights, 2)
    assert sorted(sum(shards, [])) == sorted(weights)  # each file in exactly one shard
    assert [sum(weights[f] for f in s) for s in shards] == [11.0, 11.0]
    assert shard_files(weights, 2) == shards  # deterministic
    assert shard_files(weights, 1) == [sorted(weights, key=lambda f: -weights[f])]


def test_a_shard_is_chosen_by_measured_seconds_and_a_bad_spec_is_named():
    files = {"a.py": 4, "b.py": 1, "c.py": 1, "new.py": 6}  # tests per file
    measured = {"a.py": 40.0, "b.py": 1.0, "c.py": 9.0, "gone.py": 99.0}
    shards = [select_shard(files, f"{i}/2", measured) for i in range(2)]
    assert sorted(shards[0] + shards[1]) == sorted(files)  # each collected file exactly once
    # new.py weighs 6 tests x (50 s / 6 measured tests) = 50 s: as much as the three others
    assert shards == [["new.py"], ["a.py", "c.py", "b.py"]]
    assert select_shard(files, "0/1", {}) == sorted(files, key=lambda f: (-files[f], f))
    for bad in ("2/2", "1", "-1/2", "a/b", "0/0"):
        with pytest.raises(pytest.UsageError, match=f"--shard must be I/N .*got '{bad}'"):
            select_shard(files, bad, measured)


def test_the_runner_reads_durations_from_junit_reports(tmp_path, monkeypatch):
    report = tmp_path / "r.xml"
    report.write_text(
        '<testsuites><testsuite><testcase classname="tests.test_metrics" name="a" time="1.5"/>'
        '<testcase classname="tests.test_metrics" name="b" time="2"/>'
        '<testcase classname="tests.recipes.test_offline_vf_jepa.TestX" name="c" time="3"/>'
        "</testsuite></testsuites>"
    )
    assert parallel.file_seconds([report]) == {
        "tests/recipes/test_offline_vf_jepa.py": 3.0,
        "tests/test_metrics.py": 3.5,
    }
    monkeypatch.setenv("TEST_SHARDS", "0")
    with pytest.raises(SystemExit, match="TEST_SHARDS must be a positive integer, got '0'"):
        parallel.shard_count()
