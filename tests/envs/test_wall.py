"""The Wall simulator: collisions, door crossing, rasterizer, task sampling."""

import pytest
import torch

from torchrl_jepa.tasks.wall import sim as wall


def _random_rollout(preset: str, batch: int, steps: int, seed: int):
    """Random displacement rollouts; yields (p, q, layouts) for every step."""
    g = torch.Generator().manual_seed(seed)
    layouts = wall.sample_layouts(batch, g)
    p = wall.sample_free_positions(layouts, g)
    max_norm = wall.PRESETS[preset].max_norm
    for _ in range(steps):
        # a mix of norms, many above the bound (clipped), some pushing straight at walls
        a = torch.randn(batch, 2, generator=g) * max_norm
        axis_aligned = torch.rand(batch, generator=g) < 0.25
        a[axis_aligned, 1] = 0.0
        q = wall.step_positions(p, a, layouts, max_norm)
        yield p, q, layouts
        p = q


def _pixel_of(positions: torch.Tensor) -> torch.Tensor:
    return (positions + 0.5).floor().long()  # pixel i covers [i - 0.5, i + 0.5)


@pytest.mark.parametrize("preset", ["ws", "wb"])
def test_random_rollouts_never_enter_walls_nor_cross_outside_door(preset):
    total_steps = crossings = 0
    for p, q, layouts in _random_rollout(preset, batch=200, steps=50, seed=1):  # 10k agent-steps
        total_steps += len(p)
        assert wall.is_free(q, layouts).all()
        walls = wall.render_walls(layouts)
        px = _pixel_of(q)
        assert (walls[torch.arange(len(q)), px[:, 1], px[:, 0]] == 0).all(), "agent on a wall pixel"
        step = torch.linalg.vector_norm(q - p, dim=-1)
        assert (step <= wall.PRESETS[preset].max_norm + 1e-5).all()
        changed = wall.side_of_wall(p, layouts) != wall.side_of_wall(q, layouts)
        if changed.any():
            wx, dy = layouts[changed, 0].float(), layouts[changed, 1].float()
            s = (wx - p[changed, 0]) / (q[changed, 0] - p[changed, 0])
            y_at_wall = p[changed, 1] + s * (q[changed, 1] - p[changed, 1])
            assert ((y_at_wall - dy).abs() < wall.DOOR_HEIGHT / 2).all(), "crossed outside the door"
            crossings += int(changed.sum())
    assert total_steps == 10_000
    assert crossings > 0  # the check above was exercised


def test_straight_push_through_door_crosses_and_against_wall_stops():
    layouts = torch.tensor([[30, 20], [30, 20]])
    start = torch.tensor([[20.0, 20.0], [20.0, 40.0]])  # level with the door / with the wall
    p = start
    for _ in range(12):
        p = wall.step_positions(p, torch.tensor([[1.8, 0.0], [1.8, 0.0]]), layouts, 1.8)
    assert p[0, 0] > 30 + 1.5, "the push through the door must cross"
    assert p[0, 0] == pytest.approx(20 + 12 * 1.8, abs=1e-4)
    face = 30 - wall.WALL_THICKNESS / 2
    assert p[1, 0] == pytest.approx(face - wall.COLLISION_MARGIN, abs=1e-4), (
        "stops just before the wall"
    )
    assert p[1, 1] == pytest.approx(40.0)


def test_border_stop_and_grazing_motion():
    layouts = torch.tensor([[30, 20]])
    p = wall.step_positions(torch.tensor([[2.0, 30.0]]), torch.tensor([[-1.8, 0.0]]), layouts, 1.8)
    assert p[0, 0] == pytest.approx(wall.FREE_LO + wall.COLLISION_MARGIN, abs=1e-5)
    # nearly parallel to the wall face, just outside it: must not end on the face
    p0 = torch.tensor([[28.5 - 1e-3 + 1e-4, 40.0]])
    q = wall.step_positions(p0, torch.tensor([[0.003, -1.8]]), layouts, 1.8)
    assert wall.is_free(q, layouts).all()


def test_action_norm_is_clipped():
    layouts = torch.tensor([[30, 20]])
    q = wall.step_positions(torch.tensor([[10.0, 30.0]]), torch.tensor([[0.0, 10.0]]), layouts, 3.6)
    assert q[0, 1] == pytest.approx(33.6)


def test_bad_actions_and_layouts_raise():
    layouts = torch.tensor([[30, 20]])
    p = torch.tensor([[10.0, 30.0]])
    with pytest.raises(ValueError, match=r"actions must have shape \[\.\.\., 2\], got \[1, 3\]"):
        wall.step_positions(p, torch.zeros(1, 3), layouts, 1.8)
    with pytest.raises(ValueError, match="finite"):
        wall.step_positions(p, torch.tensor([[float("nan"), 0.0]]), layouts, 1.8)
    with pytest.raises(ValueError, match="wall_x"):
        wall.render(p, torch.tensor([[5, 20]]))
    with pytest.raises(ValueError, match="unknown Wall preset 'wx'"):
        wall.get_preset("wx")


def test_rasterizer_blob_centroid_and_peak():
    g = torch.Generator().manual_seed(0)
    layouts = wall.sample_layouts(500, g)
    pos = 6 + torch.rand(500, 2, generator=g) * 52  # >= 4 sigma from the image edge
    frames = wall.render(pos, layouts)
    assert frames.shape == (500, 2, 64, 64) and frames.dtype == torch.uint8
    blob = frames[:, 0].double()
    grid = torch.arange(64, dtype=torch.double)
    mass = blob.sum((1, 2))
    cx = (blob.sum(1) * grid).sum(1) / mass
    cy = (blob.sum(2) * grid).sum(1) / mass
    err = torch.stack([cx, cy], -1) - pos.double()
    assert err.abs().max() < 0.1
    assert (
        frames[:, 0].amax((1, 2)).min() >= 255 * 0.7
    )  # peak 255 at a pixel centre, >= 0.74 off-centre
    # the windowed rasterizer equals the full formula everywhere
    full = (
        255
        * torch.exp(
            -((grid - pos[:, None, None, 0]) ** 2 + (grid[:, None] - pos[:, None, None, 1]) ** 2)
            / (2 * wall.BLOB_SIGMA**2)
        )
    ).round()
    assert (full - blob).abs().max() <= 1


def test_walls_channel_matches_layout():
    layouts = torch.tensor([[20, 10], [43, 53], [31, 30]])
    walls = wall.render(torch.full((3, 2), 10.0), layouts)[:, 1]
    for img, (wx, dy) in zip(walls, layouts.tolist(), strict=True):
        expected = torch.zeros(64, 64, dtype=torch.uint8)
        expected[0, :] = expected[-1, :] = expected[:, 0] = expected[:, -1] = 255
        for x in range(wx - 1, wx + 2):
            for y in range(64):
                if abs(y - dy) > 4:
                    expected[y, x] = 255
        assert torch.equal(img, expected)
    # the door is 9 px tall
    assert int((walls[2, :, 31] == 0).sum()) == 9


def test_start_goal_on_opposite_sides_away_from_walls():
    g = torch.Generator().manual_seed(3)
    layouts = wall.sample_layouts(2000, g)
    start, goal = wall.sample_start_goal(layouts, g)
    assert (wall.side_of_wall(start, layouts) != wall.side_of_wall(goal, layouts)).all()
    for p in (start, goal):
        assert wall.is_free(p, layouts).all()
        dist_to_wall = (p[:, 0] - layouts[:, 0].float()).abs() - wall.WALL_THICKNESS / 2
        assert (dist_to_wall >= wall.TASK_MARGIN - 1e-4).all()
        assert (p >= wall.FREE_LO + wall.TASK_MARGIN - 1e-4).all()
        assert (p <= wall.FREE_HI - wall.TASK_MARGIN + 1e-4).all()
    left_start = ~wall.side_of_wall(start, layouts)
    assert 0.45 < left_start.float().mean() < 0.55  # sides are swapped half of the time


def test_layout_ranges_are_covered():
    layouts = wall.sample_layouts(20000, torch.Generator().manual_seed(0))
    assert (
        layouts[:, 0].min() == wall.WALL_X_RANGE[0]
        and layouts[:, 0].max() == wall.WALL_X_RANGE[1] - 1
    )
    assert (
        layouts[:, 1].min() == wall.DOOR_Y_RANGE[0]
        and layouts[:, 1].max() == wall.DOOR_Y_RANGE[1] - 1
    )


def _brute_force_geodesic(p, q, layout):
    """Shortest free polyline p -> (door corners, any order) -> q, visibility by dense sampling."""
    import itertools
    import math

    corners = wall.door_corners(layout[None])[0].tolist()
    lay = layout[None]

    def visible(a, b):
        t = torch.linspace(0, 1, 400)[:, None]
        pts = torch.tensor(a) + t * (torch.tensor(b) - torch.tensor(a))
        # shrink the walls by 1e-3 so that grazing a corner or a face counts as free
        wx, dy = layout.tolist()
        in_x = (pts[:, 0] - wx).abs() < wall.WALL_THICKNESS / 2 - 1e-3
        in_wall = in_x & ((pts[:, 1] - dy).abs() > wall.DOOR_HEIGHT / 2 + 1e-3)
        return not in_wall.any()

    best = math.inf
    for r in range(0, 5):
        for seq in itertools.permutations(corners, r):
            path = [p, *seq, q]
            if all(visible(a, b) for a, b in zip(path[:-1], path[1:], strict=True)):
                best = min(
                    best, sum(math.dist(a, b) for a, b in zip(path[:-1], path[1:], strict=True))
                )
    del lay
    return best


def test_geodesic_distance_matches_brute_force_and_hand_cases():
    layouts = torch.tensor([[30, 20]])
    straight = wall.geodesic_distance(
        torch.tensor([10.0, 20.0]), torch.tensor([50.0, 20.0]), layouts[0]
    )
    assert straight.item() == pytest.approx(40.0)  # level with the door: a straight line
    around = wall.geodesic_distance(
        torch.tensor([10.0, 50.0]), torch.tensor([50.0, 50.0]), layouts[0]
    )
    import math

    hand = math.dist((10, 50), (28.5, 24.5)) + 3 + math.dist((31.5, 24.5), (50, 50))
    assert around.item() == pytest.approx(hand, rel=1e-5)
    g = torch.Generator().manual_seed(0)
    lay = wall.sample_layouts(30, g)
    p = wall.sample_free_positions(lay, g)
    q = wall.sample_free_positions(lay, g)
    geo = wall.geodesic_distance(p, q, lay)
    assert (geo >= torch.linalg.vector_norm(p - q, dim=-1) - 1e-4).all()
    assert torch.allclose(geo, wall.geodesic_distance(q, p, lay), atol=1e-4)  # symmetric
    for i in range(30):
        ref = _brute_force_geodesic(p[i].tolist(), q[i].tolist(), lay[i])
        assert geo[i].item() == pytest.approx(ref, rel=1e-4, abs=1e-3)
