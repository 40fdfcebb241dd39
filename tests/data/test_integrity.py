"""Datasets cannot load silently corrupt: truncated, zeroed, partly modified or incomplete
arrays raise DatasetError naming the file and the regenerating command; loading never writes;
interrupted writers' leftovers are removed; an unwritable destination fails before generating."""

import json
import os
import shutil
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_jepa.data import DatasetError, load_dataset, remove_stale_writes
from torchrl_jepa.data.format import SAMPLED_BLOCK_BYTES as _BLOCK
from torchrl_jepa.data.format import SAMPLED_BLOCKS as _BLOCKS
from torchrl_jepa.generate import generate_dataset

REGENERATE = (
    r"regenerate it with `python -m torchrl_jepa\.data generate --task ws --layout fixed "
    r"--num-trajectories 6 --length 64 --seed 3 --out .* --overwrite`"
)


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A 6-trajectory WS dataset (pixels 6.4 MiB: the fast check samples it)."""
    path = tmp_path_factory.mktemp("pristine") / "ws"
    return generate_dataset("ws", path, num_trajectories=6, seed=3, progress=False).path


@pytest.fixture
def copy(pristine, tmp_path):
    """A fresh copy of the pristine dataset to damage."""
    return shutil.copytree(pristine, tmp_path / "ws")


def _files(path):
    return {f: (f.stat().st_size, f.stat().st_mtime_ns) for f in path.rglob("*") if f.is_file()}


def test_a_pristine_dataset_passes_every_verification(copy):
    assert load_dataset(copy, verify="full").data["pixels"].shape == (390, 2, 64, 64)
    for mode in ("size", "fast"):
        assert load_dataset(copy, verify=mode).num_trajectories == 6
    with pytest.raises(ValueError, match="verify must be one of"):
        load_dataset(copy, verify="quick")


def test_loading_never_writes(copy):
    before = _files(copy)
    ds = load_dataset(copy)
    ds.data["pixels"][:10] = 7  # a private copy-on-write mapping: the file keeps its bytes
    ds.data["action"].zero_()
    del ds
    assert _files(copy) == before
    assert load_dataset(copy, verify="full").data["action"].abs().sum() > 0


def test_a_truncated_array_is_refused_and_left_as_it_is(copy):
    pixels = copy / "data" / "pixels.memmap"
    size = pixels.stat().st_size
    with open(pixels, "r+b") as f:
        f.truncate(size // 2)
    with pytest.raises(
        DatasetError, match=rf"pixels\.memmap holds {size // 2} bytes.*{REGENERATE}"
    ):
        load_dataset(copy, verify="size")
    assert pixels.stat().st_size == size // 2, "loading must not extend the file"


@pytest.mark.parametrize("name", ["pixels", "action", "next/done", "episode"])
def test_an_array_replaced_by_zeros_of_the_same_size_is_refused(copy, name):
    file = copy / "data" / f"{name}.memmap"
    file.write_bytes(bytes(file.stat().st_size))
    with pytest.raises(DatasetError, match=rf"content of .*{name}\.memmap differs.*{REGENERATE}"):
        load_dataset(copy)  # the default, fast check


def test_a_modified_byte_between_sampled_blocks_needs_the_full_check(copy):
    file = copy / "data" / "pixels.memmap"
    size = file.stat().st_size
    stride = (size - _BLOCK) // (_BLOCKS - 1)
    offset = _BLOCK + (stride - _BLOCK) // 2  # between the first two sampled blocks
    assert stride > _BLOCK  # the blocks leave gaps
    with open(file, "r+b") as f:
        f.seek(offset)
        byte = f.read(1)
        f.seek(offset)
        f.write(bytes([byte[0] ^ 0xFF]))
    load_dataset(copy)  # sampled blocks cannot see it (documented)
    with pytest.raises(DatasetError, match=r"pixels\.memmap differs.*sha256 mismatch"):
        load_dataset(copy, verify="full")
    cli = [sys.executable, "-m", "torchrl_jepa.data", "verify", str(copy)]
    result = subprocess.run(cli, capture_output=True, text=True, timeout=120)
    assert result.returncode == 1 and "pixels.memmap differs" in result.stderr
    assert "--overwrite" in result.stderr


def test_the_verify_command_passes_a_pristine_dataset(pristine, capsys):
    from torchrl_jepa.generate import main

    main(["verify", str(pristine)])  # in process (the failing case above runs the real CLI)
    assert "every byte matches meta.json" in capsys.readouterr().out


def test_missing_files_and_bad_metadata_are_dataset_errors(copy):
    (copy / "data" / "meta.json").unlink()  # tensordict's own metadata: not needed to load
    assert load_dataset(copy, verify="full").num_trajectories == 6
    meta = json.loads((copy / "meta.json").read_text())
    (copy / "meta.json").write_text(json.dumps({**meta, "num_frames": 100}))
    with pytest.raises(DatasetError, match="says 100 frames"):
        load_dataset(copy)
    (copy / "meta.json").write_text(json.dumps(meta))
    (copy / "data" / "step.memmap").unlink()
    with pytest.raises(DatasetError, match=rf"step\.memmap is missing.*{REGENERATE}"):
        load_dataset(copy)
    (copy / "meta.json").write_text(json.dumps({k: v for k, v in meta.items() if k != "arrays"}))
    with pytest.raises(DatasetError, match=rf"lacks 'arrays'.*{REGENERATE}"):
        load_dataset(copy)
    broken = {**meta, "arrays": {**meta["arrays"], "pixels": {"file": "data/pixels.memmap"}}}
    (copy / "meta.json").write_text(json.dumps(broken))
    with pytest.raises(DatasetError, match="malformed integrity record 'pixels'"):
        load_dataset(copy)
    (copy / "meta.json").write_text(json.dumps({**meta, "arrays": []}))
    with pytest.raises(DatasetError, match="malformed integrity record"):
        load_dataset(copy)
    (copy / "meta.json").write_text("{not json")
    with pytest.raises(DatasetError, match="is not readable JSON"):
        load_dataset(copy)
    (copy / "meta.json").write_text(json.dumps({**meta, "format_version": 1}))
    with pytest.raises(DatasetError, match=rf"format version 1; .*{REGENERATE}"):
        load_dataset(copy)


def _leftover(parent, name, kind, pid):
    path = parent / f".{name}.{kind}-{socket.gethostname()}-{pid}-0badc0de"
    (path / "data").mkdir(parents=True)
    (path / "data" / "pixels.memmap").write_bytes(bytes(1000))
    return path


def _dead_pid():
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_leftovers_of_gone_writers_are_removed_and_reported(tmp_path):
    dead = _dead_pid()
    stale_tmp = _leftover(tmp_path, "d", "tmp", dead)
    stale_old = _leftover(tmp_path, "d", "old", dead)
    legacy = tmp_path / ".d.tmp-1a2b3c4d"  # the name of writers before pid tags
    legacy.mkdir()
    alive = _leftover(tmp_path, "d", "tmp", os.getpid())  # a writer still at work
    other = _leftover(tmp_path, "e", "tmp", dead)  # another dataset's
    ds = generate_dataset("ws", tmp_path / "d", num_trajectories=2, seed=0, progress=False)
    assert set(ds.removed_leftovers) == {stale_tmp, stale_old, legacy}
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["d", alive.name, other.name])
    assert remove_stale_writes(tmp_path / "e") == [other]


def test_the_cli_summary_names_removed_leftovers(tmp_path, capsys):
    from torchrl_jepa.generate import main

    stale = _leftover(tmp_path, "d", "tmp", _dead_pid())
    main(["generate", "--task", "ws", "--num-trajectories", "2", "--out", str(tmp_path / "d")])
    assert f"removed leftover  {stale}" in capsys.readouterr().out and not stale.exists()


def test_an_unwritable_destination_fails_before_generating(tmp_path, monkeypatch):
    from torchrl_jepa.tasks import WallTask

    def no_generation(*args, **kwargs):
        raise AssertionError("generated before checking the destination")

    monkeypatch.setattr(WallTask, "generate", no_generation)
    blocker = tmp_path / "file"
    blocker.write_text("a regular file where a folder should be")
    with pytest.raises(
        PermissionError, match=rf"to {blocker}/d: {blocker} is a file, not a folder"
    ):
        generate_dataset("ws", blocker / "d", num_trajectories=2, progress=False)
    if os.geteuid() != 0:  # root writes everywhere
        locked = tmp_path / "locked"
        locked.mkdir(mode=0o500)
        with pytest.raises(PermissionError, match="is not writable"):
            generate_dataset("ws", locked / "d", num_trajectories=2, progress=False)


def test_overwriting_leaves_nothing_behind_and_a_failed_swap_keeps_the_old(tmp_path, monkeypatch):
    target = tmp_path / "d"
    generate_dataset("ws", target, num_trajectories=2, seed=3, progress=False)
    generate_dataset("ws", target, num_trajectories=2, seed=0, overwrite=True, progress=False)
    assert [p.name for p in tmp_path.iterdir()] == ["d"]

    import torchrl_jepa.data.writing as writing_module

    real_replace, calls = os.replace, []

    def failing_replace(src, dst):
        calls.append(src)
        if len(calls) == 2:  # the new dataset into place
            raise OSError("disk full")
        real_replace(src, dst)

    monkeypatch.setattr(writing_module.os, "replace", failing_replace)
    with pytest.raises(OSError, match="disk full"):
        generate_dataset("ws", target, num_trajectories=3, seed=1, overwrite=True, progress=False)
    monkeypatch.undo()
    assert [p.name for p in tmp_path.iterdir()] == ["d"]
    assert load_dataset(target, verify="full").num_trajectories == 2


def test_loaded_arrays_equal_the_generated_ones(tmp_path):
    from torchrl_jepa.tasks import get_task

    data, meta = get_task("wb").generate(3, seed=5, progress=False)
    from torchrl_jepa.data import save_dataset

    ds = load_dataset(save_dataset(data, meta, tmp_path / "d"), verify="full")
    for key in data.keys(include_nested=True, leaves_only=True):
        assert torch.equal(ds.data[key], data[key]), key
    assert ds.meta["arrays"]["pixels"]["dtype"] == "uint8"


def test_the_recipe_regenerates_an_older_format_cache_and_refuses_a_corrupt_one(tmp_path, capsys):
    from hydra import compose, initialize_config_dir

    from torchrl_jepa.data import DatasetFormatError
    from torchrl_jepa.experiment import dataset_path, load_config, make_dataset
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    config_dir = str(Path(__file__).resolve().parents[2] / "recipes" / "config")
    with initialize_config_dir(config_dir=config_dir, version_base="1.3"):
        cfg = compose("offline_vf_jepa", ["scale=smoke", f"data.root={tmp_path}"])
    run = load_config(cfg)
    path = dataset_path(run)
    make_dataset(run, progress=False)
    meta_file = path / "meta.json"
    meta = json.loads(meta_file.read_text())
    meta_file.write_text(json.dumps({**meta, "format_version": 1}))  # an older release's cache
    assert make_dataset(run, progress=False).meta["format_version"] == 2
    assert f"regenerating {path}: written in format 1" in capsys.readouterr().out
    meta_file.write_text(json.dumps({**meta, "format_version": 7}))  # a newer release's
    with pytest.raises(DatasetFormatError, match="format version 7"):
        make_dataset(run, progress=False)
    meta_file.write_text(json.dumps(meta))
    pixels = path / "data" / "pixels.memmap"
    pixels.write_bytes(bytes(pixels.stat().st_size))
    with pytest.raises(DatasetError, match="differs from what was written"):
        make_dataset(run, progress=False)
