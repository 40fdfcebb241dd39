"""PointMaze: layout helpers, the MuJoCo env (controller, collisions, rendering) and TorchRL."""

import gc
import tempfile
from collections import deque
from pathlib import Path

import mujoco
import numpy as np
import pytest
import torch
from torchrl.envs import GymEnv
from torchrl.envs.utils import check_env_specs

import torchrl_jepa.envs  # noqa: F401  (registers torchrl_jepa/PointMaze-v0)
from torchrl_jepa.tasks.maze import MAZE_ENV_ID, MazeEnv, maze_info_reader
from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.maze.env import orthographic_fovy, to_pixel

CELL_PX = 64 / maze.MAP_SIZE  # pixels per cell (~10.67)
MUJOCO = f"mujoco {mujoco.__version__}"
# A frame of a known state (train layout 0, ball at the centre of open cell (1, 2)), rendered on
# mujoco 4.0.1, where the camera shows the whole map; every supported version must match it.
REFERENCE_FRAME = Path(__file__).parent / "data" / "maze_reference_frame.npy"
REFERENCE_CELL = (1, 2)


# ---------------------------------------------------------------------------- helpers
def _flood_fill_connected(cells: np.ndarray) -> bool:
    """Own 4-connectivity check, independent of maze.cell_distances."""
    open_rc = [tuple(rc) for rc in np.argwhere(cells)]
    seen = {open_rc[0]}
    queue = deque([open_rc[0]])
    while queue:
        r, c = queue.popleft()
        for nb in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nb[0] < maze.GRID and 0 <= nb[1] < maze.GRID and cells[nb] and nb not in seen:
                seen.add(nb)
                queue.append(nb)
    return len(seen) == len(open_rc)


def _agent_centroid(frame_chw: np.ndarray) -> np.ndarray:
    """Pixel ``(col, row)`` centroid of the green ball in a [3, 64, 64] frame."""
    f = frame_chw.astype(int)
    mask = (f[1] - f[0] > 30) & (f[1] - f[2] > 30)
    assert mask.sum() > 0, "no agent pixels in the frame"
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean(), rows.mean()])


def _cell_index(xy) -> int:
    r, c = maze.cell_of(xy)
    return int(r) * maze.GRID + int(c)


def _random_target(rng: np.random.Generator, max_norm: float = 5.0) -> np.ndarray:
    angle = rng.uniform(0, 2 * np.pi)
    return rng.uniform(0, max_norm) * np.array([np.cos(angle), np.sin(angle)])


@pytest.fixture(scope="module")
def layout():
    return maze.train_layouts()[0]


@pytest.fixture(scope="module")
def env(layout):
    """Shared env for dynamics / input checks (its frames are not asserted on: see fresh_env)."""
    env = MazeEnv(layout=layout)
    yield env
    env.close()


@pytest.fixture
def fresh_env(layout):
    """An env for pixel checks, created in the test."""
    env = MazeEnv(layout=layout)
    yield env
    env.close()


# ---------------------------------------------------------------------------- layouts
def test_sampled_layouts_are_valid_connected_and_map_correctly():
    counts = set()
    for seed in range(200):
        cells = maze.sample_layout(np.random.default_rng(seed))
        assert cells.shape == (4, 4) and cells.dtype == bool
        n_open = int(cells.sum())
        assert n_open in (8, 9)
        counts.add(n_open)
        assert _flood_fill_connected(cells), f"seed {seed} gives a disconnected layout"
        grid = np.array(maze.maze_map(cells))
        assert grid.shape == (6, 6)
        border = np.ones((6, 6), dtype=bool)
        border[1:-1, 1:-1] = False
        assert (grid[border] == 1).all()
        assert np.array_equal(grid[1:-1, 1:-1], (~cells).astype(int))
    assert counts == {8, 9}  # both open fractions occur


def test_sample_layout_is_deterministic_from_seed():
    a = maze.sample_layout(np.random.default_rng(7))
    b = maze.sample_layout(np.random.default_rng(7))
    assert np.array_equal(a, b)
    distinct = {maze.sample_layout(np.random.default_rng(s)).tobytes() for s in range(30)}
    assert len(distinct) > 20


def test_train_and_eval_layouts_are_distinct_and_disjoint():
    train = maze.train_layouts()
    assert len(train) == 5
    assert all(np.array_equal(a, b) for a, b in zip(train, maze.train_layouts(), strict=True))
    for i in range(5):
        for j in range(i + 1, 5):
            assert not np.array_equal(train[i], train[j])
    evals = maze.eval_layouts(40)
    assert len(evals) == 40
    for i, e in enumerate(evals):
        assert np.array_equal(maze.validate_layout(e), e)
        assert not any(np.array_equal(e, t) for t in train), f"eval layout {i} is a train layout"
        assert not any(np.array_equal(e, evals[j]) for j in range(i))
    assert all(np.array_equal(a, b) for a, b in zip(evals, maze.eval_layouts(40), strict=True))


def test_cell_geometry_helpers(layout):
    rc = np.array([[r, c] for r in range(4) for c in range(4)])
    centers = maze.cell_center(rc)
    assert np.array_equal(maze.cell_of(centers), rc)
    assert np.allclose(maze.cell_center([0, 0]), [-1.5, 1.5])  # row 0 at the top (+y)
    assert np.array_equal(maze.is_free(centers, layout), layout.reshape(-1))
    assert not maze.is_free(np.array([-2.5, 0.0]), layout)  # the border wall
    assert not maze.is_free(np.array([10.0, 0.0]), layout)  # off the map
    dist = maze.cell_distances(layout)
    assert (dist[layout.reshape(-1)][:, layout.reshape(-1)] >= 0).all()
    assert (dist[~layout.reshape(-1)] == -1).all()


# ---------------------------------------------------------------------------- bad input
def test_validate_layout_rejects_bad_layouts():
    with pytest.raises(ValueError, match=r"shape \[4, 4\], got \[3, 4\]"):
        maze.validate_layout(np.ones((3, 4)))
    with pytest.raises(ValueError, match=r"open cells, got 16"):
        maze.validate_layout(np.ones((4, 4)))
    seven = np.zeros((4, 4))
    seven[0] = 1
    seven[1, :3] = 1
    with pytest.raises(ValueError, match=r"open cells, got 7"):
        maze.validate_layout(seven)
    two_regions = np.zeros((4, 4))
    two_regions[0] = 1
    two_regions[2] = 1  # rows 0 and 2 open, 8 cells, no path between them
    with pytest.raises(ValueError, match="not connected"):
        maze.validate_layout(two_regions)
    with pytest.raises(ValueError, match="0 \\(wall\\) or 1 \\(open\\)"):
        maze.validate_layout(np.full((4, 4), 2))
    with pytest.raises(ValueError, match="not connected"):
        MazeEnv(layout=two_regions)


def test_env_rejects_bad_actions_and_positions(env, layout):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \[2\], got \[3\]"):
        env.step(np.zeros(3, dtype=np.float32))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0.0], dtype=np.float32))
    wall_pos = maze.cell_center(np.argwhere(~layout)[0])
    with pytest.raises(ValueError, match="start .* is not free space"):
        env.reset(options={"start": wall_pos})
    with pytest.raises(ValueError, match="goal .* is not free space"):
        env.reset(options={"goal": wall_pos})
    with pytest.raises(ValueError, match="not free space"):
        env.set_state(np.array([-2.5, 0.0]))  # border wall
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        MazeEnv(layout=layout).step(np.zeros(2))


# ---------------------------------------------------------------------------- start / goal
@pytest.mark.parametrize("index", [0, 3])
def test_reset_start_goal_rule(index):
    cells = maze.train_layouts()[index]
    env = MazeEnv(layout=cells)
    dist = maze.cell_distances(cells)
    pairs = set()
    for seed in range(150):
        obs, info = env.reset(seed=seed)
        start, goal = info["position"], info["goal_position"]
        for xy in (start, goal):
            r, c = maze.cell_of(xy)
            assert 0 <= r < 4 and 0 <= c < 4 and cells[r, c], "start/goal in a closed cell"
            # uniform in the cell with a 0.2 margin: inside the cell, away from its edges
            assert (np.abs(xy - maze.cell_center((r, c))) <= 0.3 + 1e-6).all()
            assert maze.is_free(xy, cells, maze.AGENT_RADIUS)
        d = dist[_cell_index(start), _cell_index(goal)]
        assert d >= maze.MIN_CELL_DISTANCE
        pairs.add((_cell_index(start), _cell_index(goal)))
        assert not info["is_success"]
        assert np.array_equal(obs["velocity"], np.zeros(2, dtype=np.float32))
    assert len(pairs) > 5  # the rule is exercised on many pairs, not one fixed task
    a, b = env.reset(seed=11)[1], env.reset(seed=11)[1]
    assert np.array_equal(a["position"], b["position"])
    assert np.array_equal(a["goal_position"], b["goal_position"])
    env.close()


def test_success_terminates_and_time_limit_truncates(layout):
    env = MazeEnv(layout=layout, episode_length=3)
    _, info = env.reset(seed=2)
    goal = info["goal_position"].astype(float)
    env.reset(seed=2, options={"start": goal, "goal": goal})
    _, reward, terminated, truncated, info = env.step(np.zeros(2))
    assert terminated and not truncated and reward == 1.0 and info["is_success"]
    env.reset(seed=2)
    done = [env.step(np.zeros(2))[2:4] for _ in range(3)]
    assert done == [(False, False), (False, False), (False, True)]
    env.close()


# ---------------------------------------------------------------------------- controller
def test_target_velocity_is_reached_in_open_space(env, layout):
    rng = np.random.default_rng(0)
    open_cells = np.argwhere(layout)
    env.reset(seed=0)
    for _ in range(50):
        center = maze.cell_center(open_cells[rng.integers(len(open_cells))])
        v0 = _random_target(rng, max_norm=3.0)
        target = _random_target(rng, max_norm=5.0)
        env.set_state(center, v0)
        obs, *_ = env.step(target.astype(np.float32))
        err = np.linalg.norm(env.velocity - target)
        assert err <= 0.1 * np.linalg.norm(target) + 1e-6, (v0, target, env.velocity)
        assert np.allclose(obs["velocity"], env.velocity)


def test_long_actions_are_scaled_to_max_speed(env, layout):
    env.reset(seed=0)
    center = maze.cell_center(np.argwhere(layout)[0])
    for action in ([30.0, 40.0], [-100.0, 0.0], [3.0, -7.0]):
        action = np.array(action)
        env.set_state(center, np.zeros(2))
        env.step(action.astype(np.float32))
        expected = action * (5.0 / np.linalg.norm(action))
        assert np.allclose(env.velocity, expected, atol=0.05), (action, env.velocity)
        assert np.linalg.norm(env.velocity) == pytest.approx(5.0, abs=0.05)


# ---------------------------------------------------------------------------- collisions
@pytest.mark.slow
def test_random_steps_keep_the_ball_in_free_space():
    """10 000 random steps of the physics (``move``, no frames), then 1 400 through ``step``."""
    rng = np.random.default_rng(1)
    steps = blocked = 0
    for cells in maze.train_layouts():  # 5 layouts x 2000 steps
        env = MazeEnv(layout=cells)
        env.reset(seed=int(rng.integers(1 << 30)))
        for _ in range(2000):
            target = _random_target(rng)
            env.move(target.astype(np.float32))
            steps += 1
            assert maze.is_free(env.position, env.cells), f"ball centre in a wall: {env.position}"
            blocked += np.linalg.norm(env.velocity - target) > 0.5  # a wall stopped the ball
        env.close()
    assert steps == 10_000
    assert blocked > 100, "walls were hardly ever hit: the collision check was not exercised"
    # and through step() (with frames, so fewer steps): its info and the episodes' ends
    env = MazeEnv(layout=maze.train_layouts()[0])
    env.reset(seed=0)
    episodes = 0
    for _ in range(1400):
        _, _, terminated, truncated, info = env.step(_random_target(rng).astype(np.float32))
        assert maze.is_free(env.position, env.cells), f"ball centre in a wall: {env.position}"
        assert np.allclose(info["position"], env.position)
        if terminated or truncated:
            episodes += 1
            env.reset()
    env.close()
    assert episodes > 5


# ---------------------------------------------------------------------------- rendering
def test_observation_format(fresh_env):
    obs, _ = fresh_env.reset(seed=0)
    assert set(obs) == {"pixels", "velocity", "goal_pixels"}
    for key in ("pixels", "goal_pixels"):
        assert obs[key].shape == (3, 64, 64) and obs[key].dtype == np.uint8
    assert obs["velocity"].shape == (2,) and obs["velocity"].dtype == np.float32
    assert fresh_env.observation_space.contains(obs)
    assert fresh_env.render().shape == (64, 64, 3)


def test_agent_pixels_match_position(fresh_env, layout):
    rng = np.random.default_rng(3)
    fresh_env.reset(seed=0)
    open_cells = np.argwhere(layout)
    positions = [maze.cell_center(rc) for rc in open_cells]
    positions += [maze.sample_position_in_cell(rc, rng) for rc in open_cells]
    for xy in positions:
        fresh_env.set_state(xy)
        frame = fresh_env.render().transpose(2, 0, 1)
        err = np.abs(_agent_centroid(frame) - to_pixel(xy))
        assert (err <= CELL_PX / 6).all(), (xy, _agent_centroid(frame), to_pixel(xy))
    # and in the observations along a short trajectory
    obs, info = fresh_env.reset(seed=4)
    for _ in range(10):
        err = np.abs(_agent_centroid(obs["pixels"]) - to_pixel(info["position"]))
        assert (err <= CELL_PX / 6).all(), (info["position"], _agent_centroid(obs["pixels"]))
        obs, _, _, _, info = fresh_env.step(_random_target(rng).astype(np.float32))
    assert np.allclose(to_pixel([-3.0, 3.0]), [-0.5, -0.5])  # top-left corner of the map
    assert np.allclose(to_pixel([3.0, -3.0]), [63.5, 63.5])


def test_frames_are_deterministic_and_follow_the_state(fresh_env, layout):
    fresh_env.reset(seed=0)
    a, b = maze.cell_center(np.argwhere(layout)[:2])
    fresh_env.set_state(a)
    first = fresh_env.render()
    assert np.abs(_agent_centroid(first.transpose(2, 0, 1)) - to_pixel(a)).max() <= CELL_PX / 6
    assert np.array_equal(first, fresh_env.render())
    fresh_env.set_state(b)
    other = fresh_env.render()
    assert not np.array_equal(first, other)
    fresh_env.set_state(a, (1.0, -2.0))
    assert np.array_equal(first, fresh_env.render())


def test_no_goal_marker_and_goal_pixels(fresh_env, layout):
    open_cells = np.argwhere(layout)
    start = maze.cell_center(open_cells[0])
    goal1, goal2 = maze.cell_center(open_cells[-1]), maze.cell_center(open_cells[-2])
    obs1, info1 = fresh_env.reset(seed=0, options={"start": start, "goal": goal1})
    obs2, info2 = fresh_env.reset(seed=0, options={"start": start, "goal": goal2})
    assert np.allclose(info1["goal_position"], goal1) and np.allclose(info2["goal_position"], goal2)
    assert np.abs(_agent_centroid(obs1["pixels"]) - to_pixel(start)).max() <= CELL_PX / 6
    assert np.array_equal(obs1["pixels"], obs2["pixels"]), "the goal is visible in the frame"
    assert not np.array_equal(obs1["goal_pixels"], obs2["goal_pixels"])
    # goal_pixels is the frame of the ball at the goal, at rest; the state is left unchanged
    assert np.allclose(fresh_env.position, start)
    fresh_env.set_state(goal2)
    assert np.array_equal(obs2["goal_pixels"], fresh_env.render().transpose(2, 0, 1))
    err = np.abs(_agent_centroid(obs2["goal_pixels"]) - to_pixel(goal2))
    assert (err <= CELL_PX / 6).all()
    # goal_pixels stays fixed over the episode
    fresh_env.reset(seed=0, options={"start": start, "goal": goal2})
    obs3, *_ = fresh_env.step(np.array([2.0, 0.0], dtype=np.float32))
    assert np.array_equal(obs3["goal_pixels"], obs2["goal_pixels"])


# ---------------------------------------------------------------------------- camera
def test_orthographic_fovy_follows_the_version_meaning():
    # up to 4.0 the orthographic fovy is the view height; from 4.1 an angle (degrees)
    assert orthographic_fovy(6.0, 10.0, "3.2.7") == 6.0
    assert orthographic_fovy(6.0, 10.0, "4.0.1") == 6.0
    for version in ("4.1.0", "4.12.3"):
        fovy = orthographic_fovy(6.0, 10.0, version)
        assert np.isclose(2 * 10.0 * np.tan(np.radians(fovy) / 2), 6.0)


def test_camera_shows_the_whole_map_at_the_right_scale(fresh_env, layout):
    """Every one of the 6 x 6 map cells (border walls included) is where to_pixel puts it: its
    centre pixel is wall-coloured (orange) exactly for the wall cells, floor (blue) otherwise
    (the ball's cell: green)."""
    fresh_env.reset(seed=0)
    fresh_env.set_state(maze.cell_center(REFERENCE_CELL))
    frame = fresh_env.frame().astype(int)
    walls = np.array(maze.maze_map(layout), dtype=bool)
    seen = np.zeros_like(walls)
    for r in range(maze.MAP_SIZE):
        for c in range(maze.MAP_SIZE):
            col, row = np.round(to_pixel([c + 0.5 - maze.HALF, maze.HALF - r - 0.5])).astype(int)
            red, green, blue = frame[:, row, col]
            seen[r, c] = red > blue + 50
            if (r - 1, c - 1) == REFERENCE_CELL:
                assert green > red + 50 and green > blue + 50, (MUJOCO, "ball", frame[:, row, col])
            elif not seen[r, c]:
                assert blue > red, (MUJOCO, (r, c), frame[:, row, col])
    assert np.array_equal(seen, walls), f"{MUJOCO}: wall cells seen\n{seen.astype(int)}"
    ball = _agent_centroid(frame)
    expected = to_pixel(maze.cell_center(REFERENCE_CELL))
    assert np.abs(ball - expected).max() <= 1.0, (MUJOCO, ball, expected)


def test_frames_match_the_reference_rendering(fresh_env):
    """The frame of a known state equals mujoco 4.0.1's within a few levels of 255 (any camera
    or lighting change between MuJoCo versions fails here, naming the version)."""
    fresh_env.reset(seed=0)
    fresh_env.set_state(maze.cell_center(REFERENCE_CELL))
    frame = fresh_env.frame().astype(int)
    reference = np.load(REFERENCE_FRAME).astype(int)
    diff = np.abs(frame - reference)
    assert diff.max() <= 8, (
        f"{MUJOCO}: the maze frame differs from the reference by up to {diff.max()} levels "
        f"({(diff.max(0) > 8).sum()} of 4096 pixels)"
    )


def test_a_garbage_collected_env_does_not_blank_the_frames_of_another(layout):
    """An env dropped without close() frees its render context in its own GL context, not in
    whichever is current (which would delete the other env's buffers)."""
    a = MazeEnv(layout=layout)
    before = a.reset(seed=0)[0]["pixels"]
    b = MazeEnv(layout=maze.train_layouts()[1])
    b.reset(seed=0)
    a.frame()  # a's context is current when b is collected
    del b
    gc.collect()
    after = a.reset(seed=0)[0]["pixels"]
    a.close()
    assert np.array_equal(before, after), f"frame max after collecting the other env: {after.max()}"


def test_closing_one_env_does_not_blank_the_frames_of_another(layout):
    """Each env makes its own GL context current before rendering."""
    a = MazeEnv(layout=layout)
    before = a.reset(seed=0)[0]["pixels"]
    b = MazeEnv(layout=maze.train_layouts()[1])
    b.reset(seed=0)
    b.close()
    after = a.reset(seed=0)[0]["pixels"]
    a.close()
    assert np.array_equal(before, after), f"frame max after closing the other env: {after.max()}"


def test_an_env_leaves_no_model_file_in_the_temp_dir(layout):
    """gymnasium-robotics writes the maze's MJCF to the temp dir for every env; MazeEnv removes it."""
    a = MazeEnv(layout=layout)
    path = Path(a._maze.tmp_xml_file_path)
    frame = a.reset(seed=0)[0]["pixels"]
    a.close()
    assert path.parent == Path(tempfile.gettempdir()), path
    assert not path.exists(), f"{path} is left behind"
    assert frame.max() > 0  # the env works without its file


# ---------------------------------------------------------------------------- TorchRL
def test_torchrl_gym_env_passes_check_env_specs(layout):
    env = GymEnv(MAZE_ENV_ID, layout=layout)
    env.set_info_dict_reader(maze_info_reader())
    check_env_specs(env, seed=0)
    rollout = env.rollout(5)
    assert rollout.shape == (5,)
    for key in ("pixels", "velocity", "goal_pixels"):
        assert key in rollout.keys() and ("next", key) in rollout.keys(True)
    for key in ("position", "is_success"):
        assert ("next", key) in rollout.keys(True)
    assert rollout["next", "pixels"].shape == (5, 3, 64, 64)
    assert rollout["next", "pixels"].dtype == torch.uint8
    assert rollout["next", "position"].shape == (5, 2)
    assert rollout["next", "is_success"].dtype == torch.bool
    env.close()
