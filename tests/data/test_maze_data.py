"""Maze offline datasets: format, statistics, physics and pixel consistency, determinism across
seeds and worker counts, the on-disk round trip, replay-buffer windows and the CLI."""

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from torchrl_jepa.data import load_dataset
from torchrl_jepa.generate import generate_dataset, main
from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.maze.collect import generate_maze_trajectories
from torchrl_jepa.tasks.maze.env import MAX_SPEED, to_pixel

N, LENGTH, SEED = 12, 15, 5  # 12 trajectories: two worker chunks (10 + 2), every layout twice+
FRAMES = LENGTH + 1
DT = 0.04  # 4 MuJoCo steps of 0.01 s per action


def _leaves(td):
    return sorted(td.keys(include_nested=True, leaves_only=True), key=str)


def _assert_same(a, b):
    assert _leaves(a) == _leaves(b)
    for key in _leaves(a):
        assert torch.equal(a[key], b[key]), key


def _green_centroids(pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixel ``(col, row)`` centroids [N, 2] of the green ball in frames [N, 3, 64, 64], and the
    number of ball pixels [N]."""
    f = pixels.astype(int)
    mask = (f[:, 1] - f[:, 0] > 30) & (f[:, 1] - f[:, 2] > 30)
    count = mask.sum((1, 2))
    grid = np.arange(64)
    cols = (mask.sum(1) * grid).sum(1) / np.maximum(count, 1)
    rows = (mask.sum(2) * grid).sum(1) / np.maximum(count, 1)
    return np.stack([cols, rows], -1), count


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    """A 12 x 16-frame maze dataset written by ``generate_dataset`` (in this process)."""
    return generate_dataset(
        "maze",
        tmp_path_factory.mktemp("maze") / "ds",
        num_trajectories=N,
        seed=SEED,
        length=LENGTH,
        workers=0,
        progress=False,
    )


@pytest.fixture(scope="module")
def traj(ds):
    """The dataset in memory as ``[N, FRAMES]``."""
    return ds.trajectories().clone()


# ------------------------------------------------------------------------------ format
def test_keys_shapes_and_dtypes(ds):
    data = ds.data
    n = N * FRAMES
    assert data.batch_size == (n,)
    expected = {
        "pixels": ((n, 3, 64, 64), torch.uint8),
        "velocity": ((n, 2), torch.float32),
        "position": ((n, 2), torch.float32),
        "action": ((n, 2), torch.float32),
        "layout_id": ((n,), torch.int64),
        "episode": ((n,), torch.int64),
        "step": ((n,), torch.int64),
        ("next", "done"): ((n, 1), torch.bool),
        ("next", "truncated"): ((n, 1), torch.bool),
        ("next", "terminated"): ((n, 1), torch.bool),
    }
    assert set(_leaves(data)) == set(expected)
    for key, (shape, dtype) in expected.items():
        assert tuple(data[key].shape) == shape and data[key].dtype == dtype, key
    assert "pixels" not in data["next"].keys(), "observations must not be duplicated under next"


def test_episode_step_done_and_layout_ids(traj):
    assert torch.equal(traj["step"], torch.arange(FRAMES).expand(N, FRAMES))
    assert torch.equal(traj["episode"], torch.arange(N)[:, None].expand(N, FRAMES))
    for key in ("done", "truncated"):
        flag = traj["next", key].squeeze(-1)
        assert flag[:, -1].all() and not flag[:, :-1].any(), key
    assert not traj["next", "terminated"].any(), "random data never terminates"
    ids = traj["layout_id"]
    assert (ids == ids[:, :1]).all(), "one layout per trajectory"
    assert torch.equal(ids[:, 0], torch.arange(N) % 5)


def test_meta_describes_the_data(ds, traj):
    m = ds.meta
    assert m["task"] == "maze" and m["preset"] == "maze" and m["seed"] == SEED
    assert ds.task == "maze" and ds.num_trajectories == N
    assert m["frames_per_trajectory"] == FRAMES == ds.frames_per_trajectory
    assert m["num_frames"] == N * FRAMES and m["num_trajectories"] == N
    assert m["layouts"] == [c.astype(int).tolist() for c in maze.train_layouts()]
    assert len(m["layouts"]) == 5
    assert m["action_max_norm"] == MAX_SPEED and m["action_dim"] == 2
    assert m["pixel_shape"] == [3, 64, 64] and m["substeps"] == 4
    # the realised statistics are those of the stored arrays
    a = traj["action"][:, :-1]
    norms = torch.linalg.vector_norm(a, dim=-1)
    assert m["action_norm_max"] == pytest.approx(norms.max().item(), rel=1e-6)
    assert m["action_norm_mean"] == pytest.approx(norms.mean().item(), rel=1e-5)
    speed = torch.linalg.vector_norm(traj["velocity"], dim=-1)
    assert m["speed_mean"] == pytest.approx(speed.mean().item(), rel=1e-5)
    disp = torch.linalg.vector_norm(traj["position"][:, -1] - traj["position"][:, 0], dim=-1)
    assert m["mean_displacement"] == pytest.approx(disp.mean().item(), rel=1e-5)
    cells = maze.cell_of(traj["position"].numpy())
    visited = np.mean([len({tuple(rc) for rc in t}) for t in cells])
    assert m["mean_cells_per_trajectory"] == pytest.approx(visited)
    assert json.loads((ds.path / "meta.json").read_text())["task"] == "maze"


def test_actions_are_bounded_random_target_velocities(traj):
    a = traj["action"]
    assert (a[:, -1] == 0).all(), "the last frame has no action"
    norms = torch.linalg.vector_norm(a[:, :-1], dim=-1)
    assert (norms < MAX_SPEED).all() and (norms > 0).all()
    assert norms.std() > 0.5, "norms ~ U[0, 5) are spread out"
    angle = torch.atan2(a[:, :-1, 1], a[:, :-1, 0])
    assert (angle > 0).any() and (angle < 0).any()
    assert len(torch.unique(a[:, :-1].reshape(-1, 2), dim=0)) == N * LENGTH, "i.i.d. draws"
    v0 = torch.linalg.vector_norm(traj["velocity"][:, 0], dim=-1)
    assert (v0 < MAX_SPEED).all() and (v0 > 0).any(), "random initial velocities"


# ------------------------------------------------------------------------------ physics
def test_velocity_tracks_the_target_and_positions_stay_free(traj):
    v_next = traj["velocity"][:, 1:]
    target = traj["action"][:, :-1]
    err = torch.linalg.vector_norm(v_next - target, dim=-1)
    tracked = (err < 1e-3).float().mean().item()
    assert tracked >= 0.7, f"only {tracked:.0%} of the steps reach the target velocity"
    layouts = maze.train_layouts()
    pos = traj["position"].numpy()
    ids = traj["layout_id"].numpy()
    for i in range(N):
        cells = layouts[ids[i, 0]]
        assert maze.is_free(pos[i], cells).all(), f"trajectory {i} enters a wall cell"
        # the ball (radius 0.1) barely penetrates walls on contact
        assert maze.is_free(pos[i], cells, radius=0.05).all(), f"trajectory {i}"
    start_cells = maze.cell_of(pos[:, 0])
    assert len({tuple(rc) for rc in start_cells}) > 3, "starts spread over the open cells"
    # moves are continuous: at most max speed * dt per axis and step
    step = (traj["position"][:, 1:] - traj["position"][:, :-1]).abs()
    assert (step <= MAX_SPEED * DT + 1e-4).all()
    # in free space the displacement follows the velocities at both ends of the step
    lo = torch.minimum(traj["velocity"][:, :-1], v_next) * DT - 1e-4
    hi = torch.maximum(traj["velocity"][:, :-1], v_next) * DT + 1e-4
    free_steps = err < 1e-3
    disp = traj["position"][:, 1:] - traj["position"][:, :-1]
    inside = ((disp >= lo) & (disp <= hi)).all(-1)
    assert inside[free_steps].float().mean() > 0.95
    # ... and, as the velocity ramps linearly to the target over the 4 substeps,
    # displacement = 0.01 * sum_k v_k = 0.015 v + 0.025 a
    kinematic = 0.015 * traj["velocity"][:, :-1] + 0.025 * target
    close = (disp - kinematic).abs().amax(-1) < 2e-3
    assert close[free_steps].float().mean() > 0.95


def test_pixels_show_the_ball_at_its_position_and_the_layout(traj):
    pixels = traj["pixels"].reshape(-1, 3, 64, 64).numpy()
    pos = traj["position"].reshape(-1, 2).numpy()
    centroid, count = _green_centroids(pixels)
    assert (count > 0).all(), "the ball is visible in every frame"
    err = np.linalg.norm(centroid - to_pixel(pos), axis=-1)
    assert np.median(err) < 0.8 and err.max() < 1.8, err.max()
    # wall cells render orange (red > 150), open cells blue-grey floor or the green ball
    layouts = maze.train_layouts()
    centres = to_pixel(maze.cell_center(np.argwhere(np.ones((4, 4)))))
    cols, rows = np.round(centres).astype(int).T
    ids = traj["layout_id"].reshape(-1).numpy()
    wall = pixels[:, 0, rows, cols] > 150  # [N * FRAMES, 16]
    expected = ~np.stack([layouts[i].reshape(-1) for i in ids])
    assert np.array_equal(wall, expected)
    # frames of different trajectories in the same layout differ only around the ball
    same = traj["pixels"][traj["layout_id"][:, 0] == 0][:, 0].numpy().astype(int)
    assert len(same) >= 2
    differ = (same[0] != same[1]).any(0)
    assert 0 < differ.sum() < 2 * 64  # two small ball blobs


# ------------------------------------------------------------------------------ determinism
def test_workers_do_not_change_the_data(ds):
    """Per-trajectory seeding: the dataset is the same with 2 worker processes (fresh envs) as in
    this process (whose cached envs have already simulated other trajectories)."""
    generate_maze_trajectories(3, seed=SEED + 100, length=4, workers=0, progress=False)
    data, stats = generate_maze_trajectories(N, seed=SEED, length=LENGTH, workers=2, progress=False)
    _assert_same(data, ds.data.clone())
    for key, value in stats.items():
        assert ds.meta[key] == value, key


def test_same_seed_same_data_different_seed_differs(traj):
    a, sa = generate_maze_trajectories(4, seed=SEED, length=LENGTH, workers=0, progress=False)
    b, sb = generate_maze_trajectories(4, seed=SEED, length=LENGTH, workers=0, progress=False)
    _assert_same(a, b)
    assert sa == sb
    # trajectory i depends only on (seed, i): a shorter dataset is a prefix of a longer one
    _assert_same(a, traj[:4].reshape(-1))
    c, _ = generate_maze_trajectories(4, seed=SEED + 1, length=LENGTH, workers=0, progress=False)
    for key in ("pixels", "action", "position", "velocity"):
        assert not torch.equal(a[key], c[key]), key
    assert torch.equal(a["layout_id"], c["layout_id"]), "layouts are fixed, not seeded"


# ------------------------------------------------------------------------------ disk, buffer
def test_replay_buffer_windows_are_contiguous(ds):
    rb = ds.replay_buffer(batch_size=4, slice_len=5, generator=torch.Generator().manual_seed(0))
    starts = []
    for _ in range(10):
        batch = rb.sample()
        assert batch.shape == (4, 5)
        assert batch["pixels"].shape == (4, 5, 3, 64, 64) and batch["pixels"].dtype == torch.uint8
        assert batch["velocity"].shape == (4, 5, 2) and batch["velocity"].dtype == torch.float32
        assert batch["action"].shape == (4, 5, 2)
        assert (batch["episode"] == batch["episode"][:, :1]).all()
        assert (batch["layout_id"] == batch["layout_id"][:, :1]).all()
        assert (batch["step"][:, 1:] - batch["step"][:, :-1] == 1).all()
        assert (batch["step"][:, -1] <= LENGTH).all()
        # the window is the stored data of its frames
        flat = batch["episode"] * FRAMES + batch["step"]
        assert torch.equal(batch["velocity"], ds.data["velocity"][flat])
        assert torch.equal(batch["pixels"], ds.data["pixels"][flat])
        starts.append(batch["step"][:, 0])
    starts = torch.cat(starts)
    assert starts.min() >= 0 and starts.max() <= FRAMES - 5


def test_reload_gives_the_same_dataset(ds):
    again = load_dataset(ds.path)
    assert again.meta == ds.meta
    _assert_same(again.data.clone(), ds.data.clone())


def test_existing_directory_is_not_replaced_without_overwrite(tmp_path):
    out = tmp_path / "d"
    first = generate_dataset(
        "maze", out, num_trajectories=2, seed=0, length=3, workers=0, progress=False
    )
    before = first.data["action"].clone()
    with pytest.raises(FileExistsError, match="already exists"):
        generate_dataset(
            "maze", out, num_trajectories=3, seed=1, length=3, workers=0, progress=False
        )
    kept = load_dataset(out)
    assert kept.num_trajectories == 2 and torch.equal(kept.data["action"], before)
    replaced = generate_dataset(
        "maze", out, num_trajectories=3, seed=1, length=3, overwrite=True, workers=0, progress=False
    )
    assert replaced.num_trajectories == 3 and replaced.meta["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d"], "no temporary directory left"


def test_interrupted_write_leaves_nothing_loadable(tmp_path, monkeypatch):
    import torchrl_jepa.data.writing as writing_module

    def crash(*args, **kwargs):
        raise KeyboardInterrupt("killed while writing the metadata")

    monkeypatch.setattr(writing_module.json, "dump", crash)
    with pytest.raises(KeyboardInterrupt):
        generate_dataset(
            "maze", tmp_path / "x", num_trajectories=2, length=3, workers=0, progress=False
        )
    assert list(tmp_path.iterdir()) == [], "neither the dataset nor its temporary directory"


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"num_trajectories": 0}, "num_trajectories must be >= 1, got 0"),
        ({"length": 0}, "length must be >= 1, got 0"),
        ({"workers": -1}, "workers must be >= 0, got -1"),
    ],
)
def test_bad_arguments(tmp_path, kwargs, message):
    base = {"num_trajectories": 2, "length": 3, "workers": 0, "progress": False}
    with pytest.raises(ValueError, match=message):
        generate_maze_trajectories(**{**base, **kwargs})
    with pytest.raises(ValueError, match=message):
        generate_dataset("maze", tmp_path / "bad", **{**base, **kwargs})
    assert not (tmp_path / "bad").exists()


def test_cli_generates_and_prints_summary(tmp_path, capsys):
    out = tmp_path / "cli"
    cmd = [sys.executable, "-m", "torchrl_jepa.data", "generate", "--preset", "maze"]
    args = ["--num-trajectories", "4", "--length", "5", "--out", str(out), "--no-progress"]
    result = subprocess.run(
        cmd + args + ["--workers", "0"], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    assert f"maze dataset written to {out}" in result.stdout
    assert "4 x 6 frames = 24 frames" in result.stdout
    assert "layouts           5; cells visited per trajectory" in result.stdout
    assert "frames/s" in result.stdout and "size on disk" in result.stdout
    ds = load_dataset(out)
    assert ds.num_trajectories == 4 and ds.frames_per_trajectory == 6 and ds.task == "maze"
    direct, _ = generate_maze_trajectories(4, seed=0, length=5, workers=0, progress=False)
    _assert_same(ds.data.clone(), direct)  # the CLI's default seed is 0
    # bad input is reported as a usage error (exit status 2), in process
    with pytest.raises(SystemExit) as exit_info:
        main("generate --preset maze --num-trajectories 0 --out".split() + [str(tmp_path / "z")])
    assert exit_info.value.code == 2
    assert "error: --num-trajectories must be >= 1, got 0" in capsys.readouterr().err
    assert not (tmp_path / "z").exists()


def test_the_validation_split_generates_on_its_four_training_mazes_only():
    from torchrl_jepa.tasks import get_task

    task = get_task("maze", split="validation")
    data, meta = task.generate(4, seed=0, length=2, progress=False, workers=0)
    assert meta["layout_mode"] == "validation" and len(meta["layouts"]) == 4
    fit = {np.asarray(c, dtype=bool).tobytes() for c in meta["layouts"]}
    assert fit == {c.tobytes() for c in task.layouts("train")}
    assert not fit & {c.tobytes() for c in task.layouts("eval")}
    assert set(data["layout_id"].tolist()) <= set(range(4))
