"""WS/WB datasets: statistics, crossing split, determinism, on-disk format, replay buffer, CLI."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.integrate
import scipy.special
import scipy.stats
import torch

from torchrl_jepa.data import (
    FORMAT_VERSION,
    DatasetError,
    load_dataset,
)
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.collect import generate_wall_trajectories


@pytest.fixture(scope="module", params=["ws", "wb"])
def generated(request):
    """200 trajectories of each preset, in memory."""
    data, stats = generate_wall_trajectories(
        request.param, num_trajectories=200, seed=7, progress=False
    )
    return request.param, data.reshape(200, 65), stats


def _clipped_normal_moments(mean, std, lo, hi):
    """Mean and std of clip(N(mean, std), lo, hi), by numerical integration."""
    x = np.linspace(lo, hi, 200001)
    pdf = scipy.stats.norm.pdf(x, mean, std)
    p_lo, p_hi = scipy.stats.norm.cdf(lo, mean, std), scipy.stats.norm.sf(hi, mean, std)
    m1 = scipy.integrate.trapezoid(x * pdf, x) + lo * p_lo + hi * p_hi
    m2 = scipy.integrate.trapezoid(x**2 * pdf, x) + lo**2 * p_lo + hi**2 * p_hi
    return m1, math.sqrt(m2 - m1**2), p_lo, p_hi


def test_action_norm_statistics_and_clipping(generated):
    preset, traj, _ = generated
    p = wall.PRESETS[preset]
    norms = torch.linalg.vector_norm(traj["action"][:, :-1], dim=-1).double()
    mean, std, p_lo, p_hi = _clipped_normal_moments(p.norm_mean, p.norm_std, p.norm_min, p.max_norm)
    n = norms.numel()  # 12,800 actions
    assert norms.mean().item() == pytest.approx(mean, abs=4 * std / math.sqrt(n))
    assert norms.std().item() == pytest.approx(std, rel=0.03)
    assert norms.min().item() >= p.norm_min - 1e-5 and norms.max().item() <= p.max_norm + 1e-5
    at_bounds = ((norms - p.norm_min).abs() < 1e-5).float().mean().item()
    assert at_bounds == pytest.approx(p_lo, abs=0.01)  # clipping, not resampling
    assert ((norms - p.max_norm).abs() < 1e-5).float().mean().item() == pytest.approx(
        p_hi, abs=0.01
    )
    assert (traj["action"][:, -1] == 0).all(), "the last frame has no action"


def test_heading_increments_have_von_mises_spread(generated):
    _, traj, _ = generated
    a = traj["action"][:, :-1].double()
    heading = torch.atan2(a[..., 1], a[..., 0])
    delta = heading[:, 1:] - heading[:, :-1]
    circular_variance = 1 - torch.exp(1j * delta).mean().abs().item()
    expected = 1 - scipy.special.i1(5.0) / scipy.special.i0(5.0)  # 0.1066 for kappa = 5
    assert circular_variance == pytest.approx(expected, rel=0.05)
    assert abs(torch.sin(delta).mean().item()) < 0.02  # centred on 0


def test_exact_crossing_split_verified_on_positions(generated):
    _, traj, stats = generated
    side = wall.side_of_wall(traj["position"], traj["layout"])
    crosses = side[:, 0] != side[:, -1]
    never = (side == side[:, :1]).all(1)
    assert int(crosses.sum()) == 100 and int(never.sum()) == 100
    assert stats["crossing_count"] == 100 and stats["crossing_fraction"] == 0.5
    # every stored position is free space (never inside a wall)
    assert wall.is_free(traj["position"].reshape(-1, 2), traj["layout"].reshape(-1, 2)).all()


def test_frames_keys_and_layout_per_trajectory(generated):
    preset, traj, _ = generated
    assert traj["pixels"].dtype == torch.uint8 and traj["pixels"].shape == (200, 65, 2, 64, 64)
    assert "pixels" not in traj["next"].keys(), "observations must not be duplicated under next"
    assert (traj["layout"] == traj["layout"][:, :1]).all(), "one layout per trajectory"
    assert len({tuple(x) for x in traj["layout"][:, 0].tolist()}) > 100, "layouts are random"
    assert torch.equal(traj["step"], torch.arange(65).expand(200, 65))
    assert torch.equal(traj["episode"], torch.arange(200)[:, None].expand(200, 65))
    done = traj["next", "done"].squeeze(-1)
    assert done[:, -1].all() and not done[:, :-1].any()
    # pixels are the render of the stored positions, and steps follow the dynamics
    flat = traj.reshape(-1)
    assert torch.equal(
        flat["pixels"][:500], wall.render(flat["position"][:500], flat["layout"][:500])
    )
    nxt = wall.step_positions(
        traj["position"][:, :-1].reshape(-1, 2),
        traj["action"][:, :-1].reshape(-1, 2),
        traj["layout"][:, :-1].reshape(-1, 2),
        wall.PRESETS[preset].max_norm,
    )
    assert torch.allclose(nxt, traj["position"][:, 1:].reshape(-1, 2))


def test_same_seed_same_bytes_different_seed_differs():
    a, _ = generate_wall_trajectories("ws", 20, seed=3, progress=False)
    b, _ = generate_wall_trajectories("ws", 20, seed=3, progress=False)
    c, _ = generate_wall_trajectories("ws", 20, seed=4, progress=False)
    for key in a.keys(include_nested=True, leaves_only=True):
        assert torch.equal(a[key], b[key]), key
    assert not torch.equal(a["action"], c["action"])


def test_saved_dataset_round_trip_and_bytes(tmp_path):
    ds1 = generate_dataset("wb", tmp_path / "a", num_trajectories=10, seed=2, progress=False)
    ds2 = generate_dataset("wb", tmp_path / "b", num_trajectories=10, seed=2, progress=False)
    for f in sorted((tmp_path / "a" / "data").rglob("*.memmap")):
        twin = tmp_path / "b" / f.relative_to(tmp_path / "a")
        assert f.read_bytes() == twin.read_bytes(), f.name
    assert ds1.meta == ds2.meta
    meta = json.loads((tmp_path / "a" / "meta.json").read_text())
    assert (
        meta["format_version"] == FORMAT_VERSION
        and meta["preset"] == "wb"
        and meta["task"] == "wall"
    )
    assert meta["num_frames"] == 650 and meta["crossing_count"] == 5
    assert ds1.trajectories().shape == (10, 65)
    assert ds1.data["pixels"].dtype == torch.uint8


def test_load_errors(tmp_path):
    with pytest.raises(DatasetError, match="does not exist"):
        load_dataset(tmp_path / "nope")
    ds = generate_dataset("ws", tmp_path / "d", num_trajectories=4, seed=0, progress=False)
    (ds.path / "meta.json").unlink()
    with pytest.raises(DatasetError, match="incomplete"):
        load_dataset(ds.path)
    ds = generate_dataset("ws", tmp_path / "e", num_trajectories=4, seed=0, progress=False)
    meta = json.loads((ds.path / "meta.json").read_text())
    meta["format_version"] = 999
    (ds.path / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(DatasetError, match="format version 999"):
        load_dataset(ds.path)
    with pytest.raises(FileExistsError, match="already exists"):
        generate_dataset("ws", ds.path, num_trajectories=4, progress=False)
    with pytest.raises(ValueError, match="unknown task 'maze2'"):
        generate_dataset("maze2", tmp_path / "m", progress=False)


def test_interrupted_write_leaves_nothing_loadable(tmp_path, monkeypatch):
    import torchrl_jepa.data.writing as writing_module

    data, stats = generate_wall_trajectories("ws", 4, seed=0, progress=False)

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed while writing the metadata")

    monkeypatch.setattr(writing_module.json, "dump", crash)
    with pytest.raises(KeyboardInterrupt):
        writing_module.save_dataset(data, {"task": "wall", **stats}, tmp_path / "x")
    assert not (tmp_path / "x").exists()
    assert list(tmp_path.iterdir()) == [], "the temporary directory is cleaned up"


def test_overwrite_replaces_atomically(tmp_path):
    generate_dataset("ws", tmp_path / "d", num_trajectories=4, seed=0, progress=False)
    ds = generate_dataset(
        "ws", tmp_path / "d", num_trajectories=6, seed=1, overwrite=True, progress=False
    )
    assert ds.num_trajectories == 6
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"]


def test_replay_buffer_windows_are_contiguous(tiny_ws):
    rb = tiny_ws.replay_buffer(
        batch_size=32, slice_len=17, generator=torch.Generator().manual_seed(0)
    )
    for _ in range(5):
        batch = rb.sample()
        assert batch.shape == (32, 17)
        assert batch["pixels"].shape == (32, 17, 2, 64, 64) and batch["pixels"].dtype == torch.uint8
        assert batch["action"].shape == (32, 17, 2) and batch["action"].dtype == torch.float32
        assert (batch["episode"] == batch["episode"][:, :1]).all()
        assert (batch["step"][:, 1:] - batch["step"][:, :-1] == 1).all()
        assert (batch["step"][:, -1] <= 64).all()
    starts = torch.cat([rb.sample()["step"][:, 0] for _ in range(30)])
    assert starts.min() == 0 and starts.max() == 48, "every window start is reachable"


def test_replay_buffer_is_reproducible_and_validates(tiny_ws):
    a = tiny_ws.replay_buffer(8, generator=torch.Generator().manual_seed(1)).sample()
    b = tiny_ws.replay_buffer(8, generator=torch.Generator().manual_seed(1)).sample()
    assert torch.equal(a["episode"], b["episode"]) and torch.equal(a["step"], b["step"])
    with pytest.raises(ValueError, match="slice_len must lie in"):
        tiny_ws.replay_buffer(8, slice_len=1)
    with pytest.raises(ValueError, match="slice_len must lie in"):
        tiny_ws.replay_buffer(8, slice_len=66)
    with pytest.raises(ValueError, match="batch_size must be >= 1"):
        tiny_ws.replay_buffer(0)
    with pytest.raises(RuntimeError):
        tiny_ws.replay_buffer(8).extend(tiny_ws.data[:2])  # read-only


def test_cli_generates_and_prints_summary(tmp_path):
    out = tmp_path / "cli"
    cmd = [
        sys.executable,
        "-m",
        "torchrl_jepa.data",
        "generate",
        "--preset",
        "wb",
        "--num-trajectories",
        "8",
        "--seed",
        "0",
        "--out",
        str(out),
        "--no-progress",
    ]
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "crossing the wall 4 (50.0%)" in result.stdout and "frames/s" in result.stdout
    assert load_dataset(out).num_trajectories == 8
    bad = subprocess.run(
        cmd[:4] + ["--preset", "maze9", "--out", str(tmp_path / "z")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert bad.returncode == 2 and "invalid choice: 'maze9'" in bad.stderr
