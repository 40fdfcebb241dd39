"""Writing datasets never deletes what is not a dataset, never fills a disk silently, and a
cache is used only when it holds the data its name stands for."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_jepa.data import DatasetError, load_dataset, save_dataset
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.generate import main as generate_main
from torchrl_jepa.tasks import get_task

ROOT = Path(__file__).resolve().parents[2]


def _cli(*args):
    return subprocess.run(
        [sys.executable, "-m", "torchrl_jepa.data", *map(str, args)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )


# ---- 1. --overwrite replaces only a dataset this library wrote


def test_overwrite_refuses_a_folder_that_is_not_a_dataset(tmp_path):
    folder = tmp_path / "my-files"
    (folder / "thesis").mkdir(parents=True)
    (folder / "notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match=r"my-files.*not a dataset.*notes\.txt"):
        generate_dataset("ws", folder, num_trajectories=2, overwrite=True, progress=False)
    result = _cli("generate", "--task", "ws", "--num-trajectories", 2, "--out", folder,
                  "--overwrite", "--no-progress")  # fmt: skip
    assert result.returncode != 0 and "not a dataset" in result.stderr
    assert (folder / "notes.txt").read_text() == "keep me" and (folder / "thesis").is_dir()
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me too")
    with pytest.raises(FileExistsError, match="is a file"):
        generate_dataset("ws", a_file, num_trajectories=2, overwrite=True, progress=False)
    assert a_file.read_text() == "keep me too"


def test_overwrite_replaces_a_dataset_but_not_files_put_into_it(tiny_ws, tmp_path):
    out = tmp_path / "ws"
    first = generate_dataset("ws", out, num_trajectories=2, seed=0, progress=False)
    second = generate_dataset("ws", out, num_trajectories=3, seed=1, overwrite=True, progress=False)
    assert first.num_trajectories == 2 and second.num_trajectories == 3
    (out / "my-analysis.ipynb").write_text("{}")
    with pytest.raises(FileExistsError, match=r"my-analysis\.ipynb"):
        save_dataset(tiny_ws.trajectories().reshape(-1), tiny_ws.meta, out, overwrite=True)
    assert (out / "my-analysis.ipynb").exists() and load_dataset(out).num_trajectories == 3


def test_overwrite_accepts_an_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    ds = generate_dataset("ws", tmp_path / "empty", num_trajectories=2, overwrite=True,
                          progress=False)  # fmt: skip
    assert ds.num_trajectories == 2


# ---- 2. a cache is used only when every generation setting matches


def test_check_meta_names_every_differing_generation_setting(tiny_ws):
    task = get_task("ws")
    task.check_meta(tiny_ws.meta, tiny_ws.path, num_trajectories=16, length=64, seed=0)
    with pytest.raises(DatasetError) as err:
        task.check_meta(tiny_ws.meta, tiny_ws.path, num_trajectories=1000, length=32, seed=7)
    message = str(err.value)
    for field in ("num_trajectories 16 (want 1000)", "length 64 (want 32)", "seed 0 (want 7)"):
        assert field in message, message


# ---- 9. a full disk: refused before writing, nothing half-written left


@pytest.fixture
def small_disk(tmp_path):
    """A 1 MiB tmpfs (needs root and a kernel that lets the test mount one)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    mount = tmp_path / "small-disk"
    mount.mkdir()
    if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mount)]).returncode:
        pytest.skip("cannot mount a tmpfs here (no CAP_SYS_ADMIN)")
    yield mount
    subprocess.run(["umount", str(mount)], check=False)


def test_generating_onto_a_full_disk_is_refused_before_the_work(small_disk):
    out = small_disk / "ws"
    with pytest.raises(OSError, match=r"not enough free space.*ws.*needs about .* MiB"):
        generate_dataset("ws", out, num_trajectories=16, progress=False)
    assert list(small_disk.iterdir()) == []
    result = _cli("generate", "--task", "ws", "--num-trajectories", 16, "--out", out,
                  "--no-progress")  # fmt: skip
    assert result.returncode == 2 and "not enough free space" in result.stderr
    assert "Traceback" not in result.stderr and list(small_disk.iterdir()) == []


def test_saving_onto_a_full_disk_names_the_file_and_leaves_nothing(tiny_ws, small_disk):
    (small_disk / "filler").write_bytes(b"\0" * (1024 * 1024 - 64 * 1024))
    with pytest.raises(OSError, match="not enough free space"):
        save_dataset(tiny_ws.trajectories().reshape(-1), tiny_ws.meta, small_disk / "ws")
    assert sorted(p.name for p in small_disk.iterdir()) == ["filler"]


def test_a_checkpoint_write_on_a_full_disk_names_the_file(small_disk):
    import torch

    from torchrl_jepa.io import atomic_torch_save

    target = small_disk / "checkpoints" / "last.pt"
    with pytest.raises(OSError) as err:
        atomic_torch_save({"weights": torch.zeros(2**19)}, target)  # 2 MiB on a 1 MiB disk
    assert str(target) in str(err.value) and "No space left" in str(err.value)
    assert err.value.errno == 28
    assert list(small_disk.rglob("*")) == [], "refused before anything was written"


# ---- 10. a replacement removes only the dataset's own files; meta.json points nowhere else


def _copy_dataset(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst)
    return dst


def test_overwrite_refuses_a_folder_whose_meta_json_is_not_ours(tmp_path):
    folder = tmp_path / "project"
    (folder / "data" / "raw").mkdir(parents=True)
    (folder / "meta.json").write_text('{"name": "my project", "version": 3}')
    (folder / "data" / "results.csv").write_text("a,b\n1,2\n")
    (folder / "data" / "raw" / "a.bin").write_bytes(b"\x00" * 16)
    with pytest.raises(FileExistsError, match="not a dataset written by torchrl_jepa"):
        generate_dataset("ws", folder, num_trajectories=2, overwrite=True, progress=False)
    assert (folder / "data" / "results.csv").read_text() == "a,b\n1,2\n"
    assert (folder / "data" / "raw" / "a.bin").stat().st_size == 16


def test_overwrite_refuses_a_dataset_holding_a_user_file_deep_inside(tiny_ws, tmp_path):
    out = _copy_dataset(tiny_ws.path, tmp_path / "ws")
    (out / "data" / "next" / "my-notes.txt").write_text("keep me")
    with pytest.raises(FileExistsError, match=r"data/next/my-notes\.txt"):
        generate_dataset("ws", out, num_trajectories=2, overwrite=True, progress=False)
    result = _cli("generate", "--task", "ws", "--num-trajectories", 2, "--out", out,
                  "--overwrite", "--no-progress")  # fmt: skip
    assert result.returncode == 2 and "my-notes.txt" in result.stderr
    assert (out / "data" / "next" / "my-notes.txt").read_text() == "keep me"
    assert load_dataset(out).num_trajectories == tiny_ws.num_trajectories, "left as it was"


def test_a_replaced_dataset_leaves_no_file_of_its_own_behind(tiny_ws, tmp_path):
    out = _copy_dataset(tiny_ws.path, tmp_path / "ws")
    generate_dataset("ws", out, num_trajectories=3, seed=1, overwrite=True, progress=False)
    assert load_dataset(out).num_trajectories == 3
    assert [p.name for p in tmp_path.iterdir()] == ["ws"], "no .old-* leftover"


def _point_an_array_at(out: Path, target: str) -> None:
    import json

    meta = json.loads((out / "meta.json").read_text())
    meta["arrays"]["action"]["file"] = target
    (out / "meta.json").write_text(json.dumps(meta))


@pytest.mark.parametrize("target", ["data/../../secret.memmap", "/etc/hostname", "action"])
def test_meta_json_cannot_point_an_array_outside_the_dataset(tiny_ws, tmp_path, target, capsys):
    secret = tmp_path / "secret.memmap"
    secret.write_bytes(b"\x01" * 64)
    out = _copy_dataset(tiny_ws.path, tmp_path / "sub" / "ws")
    _point_an_array_at(out, target)
    with pytest.raises(DatasetError, match="array 'action'"):
        load_dataset(out)
    with pytest.raises(SystemExit) as exit_info:  # `python -m torchrl_jepa.data verify`
        generate_main(["verify", str(out)])
    printed = capsys.readouterr()
    assert exit_info.value.code == 1 and "array 'action'" in printed.err and "OK" not in printed.out
    with pytest.raises(FileExistsError, match="array 'action'"):
        generate_dataset("ws", out, num_trajectories=2, overwrite=True, progress=False)
    assert secret.read_bytes() == b"\x01" * 64


def test_a_link_out_of_the_data_folder_is_refused(tiny_ws, tmp_path):
    outside = tmp_path / "elsewhere.memmap"
    out = _copy_dataset(tiny_ws.path, tmp_path / "ws")
    (out / "data" / "action.memmap").rename(outside)
    (out / "data" / "action.memmap").symlink_to(outside)
    with pytest.raises(DatasetError, match="outside the dataset"):
        load_dataset(out)


@pytest.mark.parametrize("value", [None, "1000", -3, 2.5, True])
def test_a_count_in_meta_json_that_is_not_a_count_is_a_dataset_error(tiny_ws, tmp_path, value):
    import json

    out = _copy_dataset(tiny_ws.path, tmp_path / "ws")
    meta = json.loads((out / "meta.json").read_text())
    meta["num_trajectories"] = value
    (out / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match=r"'num_trajectories' as .*not a count"):
        load_dataset(out)


@pytest.mark.parametrize(
    "flag,value,why",
    [("--seed", -1, r"must lie in \[0, "), ("--seed", 2**64, r"must lie in \[0, "),
     ("--num-trajectories", 0, "must be >= 1"), ("--length", 0, "must be >= 1")],
)  # fmt: skip
def test_the_cli_names_the_flag_of_a_bad_number(flag, value, why, tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:  # the CLI, in process
        generate_main(["generate", "--task", "ws", flag, str(value), "--out", str(tmp_path / "d")])
    assert exit_info.value.code == 2 and re.search(rf"error: {flag} {why}", capsys.readouterr().err)
    assert not (tmp_path / "d").exists()
    with pytest.raises(ValueError, match=rf"^{flag[2:].replace('-', '_')} {why}"):
        generate_dataset("ws", tmp_path / "d", **{flag[2:].replace("-", "_"): value})
