"""The Wall task: one batched torch simulator for data, the gymnasium env and evaluation.

Geometry (pixel units; pixel ``i`` covers ``[i - 0.5, i + 0.5]``, so pixel centres are integers):

* the arena is ``SIZE x SIZE`` = 64 x 64 pixels with a 1-px border wall (rows/columns 0 and 63),
  so the free space inside the border is ``(0.5, 62.5)^2``;
* a vertical wall ``WALL_THICKNESS`` = 3 px thick, centred on column ``wall_x`` (columns
  ``wall_x - 1 .. wall_x + 1``), with ``wall_x`` an integer in ``WALL_X_RANGE`` = [20, 44);
* a door of ``DOOR_HEIGHT`` = 9 px (rows ``door_y - 4 .. door_y + 4``) centred on the integer
  ``door_y`` in ``DOOR_Y_RANGE`` = [10, 54), so the door never touches the border.

A layout is the integer pair ``(wall_x, door_y)``; batched layouts are ``long [B, 2]``.

Dynamics (one rule everywhere): the agent moves along the straight segment ``p -> p + a``; if the
segment would enter a wall (the border or the wall outside the door), the agent stops
``COLLISION_MARGIN`` before the first contact. It never ends inside a wall and can only change
side through the door.

Stochastic variants (``task.noise``, ``task.door_closed``): Gaussian noise ``eps`` added to the
executed step ``p -> p + clip(a) + eps`` (the same collision rule), and a closed door, a barrier
across the door's middle (``x = wall_x``) that makes the wall solid; it is not rendered.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

SIZE = 64
WALL_THICKNESS = 3
DOOR_HEIGHT = 9
WALL_X_RANGE = (20, 44)
DOOR_Y_RANGE = (10, 54)
BLOB_SIGMA = 1.3
COLLISION_MARGIN = 1e-3
FREE_LO, FREE_HI = 0.5, SIZE - 1.5  # free interval inside the 1-px border

_HALF_WALL = WALL_THICKNESS / 2
_HALF_DOOR = DOOR_HEIGHT / 2
_FAR = 1e4  # "infinity" for half-plane obstacles (finite, so no inf - inf)


@dataclass(frozen=True)
class WallPreset:
    """Action statistics and episode settings of one Wall dataset (paper appendix "Wall").

    Attributes:
        name: ``"ws"`` (small actions) or ``"wb"`` (big actions).
        max_norm: L2 bound of an action (pixels per step); larger actions are rescaled to it.
        norm_mean, norm_std, norm_min: the Gaussian of the dataset's action norms, clipped to
            ``[norm_min, max_norm]``.
        episode_length: time limit of a goal-reaching episode (paper: 200 for WS, 64 for WB).
    """

    name: str
    max_norm: float
    norm_mean: float
    norm_std: float
    norm_min: float
    episode_length: int


PRESETS: dict[str, WallPreset] = {
    "ws": WallPreset(
        "ws", max_norm=1.8, norm_mean=1.0, norm_std=0.4, norm_min=0.2, episode_length=200
    ),
    "wb": WallPreset(
        "wb", max_norm=3.6, norm_mean=2.0, norm_std=0.8, norm_min=0.4, episode_length=64
    ),
}


def get_preset(preset: str | WallPreset) -> WallPreset:
    """Return the :class:`WallPreset` named ``preset`` (or ``preset`` itself)."""
    if isinstance(preset, WallPreset):
        return preset
    if preset not in PRESETS:
        raise ValueError(f"unknown Wall preset {preset!r}; valid presets: {sorted(PRESETS)}")
    return PRESETS[preset]


# --------------------------------------------------------------------------------------------
# Layouts
# --------------------------------------------------------------------------------------------
# The layout modes of a Wall task (``task.layout``):
# * ``fixed``: every trajectory, evaluation problem and value-quality pair uses PLDM's single
#   layout (``fix_wall: true`` in PLDM's ``configs/wall/``: wall x = 32, door y = 10);
# * ``random``: a layout per trajectory drawn from the *train* layouts, evaluation on the
#   *held-out* layouts (a fixed seeded split of all 24 x 44), so the problems test generalisation
#   to layouts the dataset never shows;
# * ``validation``: the model-selection protocol of ``random``: a validation part of the *train*
#   layouts (``VALIDATION_LAYOUT_FRACTION`` of them, seeded) is evaluated on, the rest is the data.
#   The held-out layouts are in neither, so choices made on it never look at the held-out split.
LAYOUT_MODES = ("fixed", "random", "validation")
PLDM_LAYOUT = (32, 10)
HELDOUT_LAYOUT_FRACTION = 0.2
VALIDATION_LAYOUT_FRACTION = 0.15  # of the train layouts
_LAYOUT_SPLIT_SEED = 20_261_214
_VALIDATION_SPLIT_SEED = 20_261_218


def all_layouts() -> torch.Tensor:
    """Every possible layout, ``long [24 * 44, 2]`` in :func:`_layout_index` order."""
    wx, dy = torch.meshgrid(torch.arange(*WALL_X_RANGE), torch.arange(*DOOR_Y_RANGE), indexing="ij")
    return torch.stack([wx, dy], -1).reshape(-1, 2)


def layout_pool(mode: str, split: str = "train") -> torch.Tensor:
    """The layouts ``long [P, 2]`` a task of layout ``mode`` draws from for ``split``.

    ``fixed``: ``[PLDM_LAYOUT]`` for both splits. ``random``: ``split="train"`` (data) and
    ``split="eval"`` (evaluation problems, value quality) are disjoint; the held-out part is
    ``HELDOUT_LAYOUT_FRACTION`` of all layouts, the same on every machine. ``validation``: the
    train layouts of ``random`` split again, ``VALIDATION_LAYOUT_FRACTION`` of them for
    ``"eval"`` and the rest for ``"train"``; neither holds a held-out layout.
    """
    if mode not in LAYOUT_MODES:
        raise ValueError(f"layout mode must be one of {list(LAYOUT_MODES)}, got {mode!r}")
    if split not in ("train", "eval"):
        raise ValueError(f"layout split must be 'train' or 'eval', got {split!r}")
    if mode == "fixed":
        return torch.tensor([PLDM_LAYOUT])
    layouts = all_layouts()
    order = torch.randperm(
        len(layouts), generator=torch.Generator().manual_seed(_LAYOUT_SPLIT_SEED)
    )
    n_eval = round(HELDOUT_LAYOUT_FRACTION * len(layouts))
    if mode == "validation":
        train = order[n_eval:].sort().values
        inner = torch.randperm(
            len(train), generator=torch.Generator().manual_seed(_VALIDATION_SPLIT_SEED)
        )
        order, n_eval = train[inner], round(VALIDATION_LAYOUT_FRACTION * len(train))
    chosen = order[:n_eval] if split == "eval" else order[n_eval:]
    return layouts[chosen.sort().values]


def sample_layouts(
    n: int, generator: torch.Generator | None = None, pool: torch.Tensor | None = None
) -> torch.Tensor:
    """Sample ``n`` layouts ``long [n, 2]`` of ``(wall_x, door_y)``: uniform over ``pool``
    (``long [P, 2]``, see :func:`layout_pool`), or over all layouts when ``pool`` is None."""
    if pool is not None:
        return pool[torch.randint(len(pool), (n,), generator=generator)]
    wall_x = torch.randint(*WALL_X_RANGE, (n,), generator=generator)
    door_y = torch.randint(*DOOR_Y_RANGE, (n,), generator=generator)
    return torch.stack([wall_x, door_y], dim=-1)


def check_layouts(layouts: torch.Tensor) -> torch.Tensor:
    """Validate ``layouts: long [..., 2]`` and return them as ``long``."""
    if layouts.shape[-1:] != (2,):
        raise ValueError(
            f"layouts must have shape [..., 2] (wall_x, door_y), got {list(layouts.shape)}"
        )
    if layouts.is_floating_point():
        raise TypeError(
            f"layouts must be integer (wall_x, door_y) pairs, got dtype {layouts.dtype}"
        )
    wx, dy = layouts[..., 0], layouts[..., 1]
    if ((wx < WALL_X_RANGE[0]) | (wx >= WALL_X_RANGE[1])).any():
        raise ValueError(f"wall_x must lie in [{WALL_X_RANGE[0]}, {WALL_X_RANGE[1]})")
    if ((dy < DOOR_Y_RANGE[0]) | (dy >= DOOR_Y_RANGE[1])).any():
        raise ValueError(f"door_y must lie in [{DOOR_Y_RANGE[0]}, {DOOR_Y_RANGE[1]})")
    return layouts.long()


def obstacle_boxes(layouts: torch.Tensor, door_open: torch.Tensor | None = None) -> torch.Tensor:
    """Axis-aligned closed obstacle boxes ``float [..., 6, 4]`` as ``(x0, y0, x1, y1)``.

    Four border half-planes, then the wall above and below the door. With ``door_open`` (bool
    ``[...]``) a seventh box ``[..., 7, 4]``: a closed door's barrier, the line ``x = wall_x``
    across the door (for an open door, a copy of the wall above it: no obstacle added).
    """
    wx = layouts[..., 0].float()
    dy = layouts[..., 1].float()
    lo, hi = torch.full_like(wx, -_FAR), torch.full_like(wx, _FAR)
    f_lo, f_hi = torch.full_like(wx, FREE_LO), torch.full_like(wx, FREE_HI)
    w0, w1 = wx - _HALF_WALL, wx + _HALF_WALL
    boxes = [
        (lo, lo, f_lo, hi),  # left border
        (f_hi, lo, hi, hi),  # right border
        (lo, lo, hi, f_lo),  # top border (small y)
        (lo, f_hi, hi, hi),  # bottom border
        (w0, lo, w1, dy - _HALF_DOOR),  # wall above the door
        (w0, dy + _HALF_DOOR, w1, hi),  # wall below the door
    ]
    if door_open is not None:  # a closed door: the segment x = wall_x across the door
        door_open = door_open.to(wx.device)
        barrier = (wx, dy - _HALF_DOOR, wx, dy + _HALF_DOOR)
        boxes.append(
            tuple(torch.where(door_open, a, b) for a, b in zip(boxes[4], barrier, strict=True))
        )
    return torch.stack([torch.stack(b, dim=-1) for b in boxes], dim=-2)


def is_free(positions: torch.Tensor, layouts: torch.Tensor) -> torch.Tensor:
    """``bool [...]``: whether each position lies strictly outside every obstacle."""
    boxes = obstacle_boxes(layouts)
    p = positions[..., None, :]
    inside = (p[..., 0] >= boxes[..., 0]) & (p[..., 0] <= boxes[..., 2])
    inside &= (p[..., 1] >= boxes[..., 1]) & (p[..., 1] <= boxes[..., 3])
    return ~inside.any(-1)


def side_of_wall(positions: torch.Tensor, layouts: torch.Tensor) -> torch.Tensor:
    """``bool [...]``: True where the agent is right of the wall centre."""
    return positions[..., 0] > layouts[..., 0].to(positions.dtype)


# --------------------------------------------------------------------------------------------
# Dynamics
# --------------------------------------------------------------------------------------------
def clip_action_norm(actions: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Rescale actions ``[..., 2]`` whose L2 norm exceeds ``max_norm``."""
    norm = torch.linalg.vector_norm(actions, dim=-1, keepdim=True)
    return actions * (max_norm / norm.clamp_min(max_norm))


def check_actions(actions: torch.Tensor) -> None:
    """Raise a clear error for actions that are not finite ``float [..., 2]``."""
    if actions.shape[-1:] != (2,):
        raise ValueError(f"actions must have shape [..., 2], got {list(actions.shape)}")
    if not torch.isfinite(actions).all():
        raise ValueError("actions must be finite, got NaN or inf")


def step_positions(
    positions: torch.Tensor,
    actions: torch.Tensor,
    layouts: torch.Tensor,
    max_norm: float,
    noise: torch.Tensor | None = None,
    door_open: torch.Tensor | None = None,
) -> torch.Tensor:
    """One step of the Wall dynamics for a batch.

    Args:
        positions: float [B, 2] agent positions (x, y), assumed free.
        actions: float [B, 2] displacements; norms above ``max_norm`` are rescaled to it.
        layouts: long [B, 2] ``(wall_x, door_y)``.
        max_norm: the preset's action bound.
        noise: float [B, 2] added to the clipped displacement (None: none; not clipped).
        door_open: bool [B], False where the door is closed (None: every door open).

    Returns:
        float [B, 2] next positions: ``p + d`` (``d = clip(a) + noise``), or the point
        ``COLLISION_MARGIN`` before the first contact with an obstacle along the segment.
    """
    check_actions(actions)
    d = clip_action_norm(actions.to(positions.dtype), max_norm)
    if noise is not None:
        d = d + noise.to(d)
    boxes = obstacle_boxes(layouts, door_open).to(positions.dtype)
    t_hit, normal_speed = _first_contact(positions, d, boxes)
    # back off so that the stop point is COLLISION_MARGIN from the contacted face (normal direction)
    t_stop = (t_hit - COLLISION_MARGIN / normal_speed.clamp_min(1e-12)).clamp(0.0, 1.0)
    t = torch.where(t_hit <= 1.0, t_stop, torch.ones_like(t_hit))
    return positions + t[..., None] * d


#: what one step of the true dynamics did; :func:`step_kinds` returns indices into it
STEP_KINDS = ("free", "border", "wall", "door")


def step_kinds(
    before: torch.Tensor, after: torch.Tensor, intended: torch.Tensor, layouts: torch.Tensor
) -> torch.Tensor:
    """What each step ``before -> after`` of the displacement ``intended`` did, as ``long [...]``
    indices into :data:`STEP_KINDS`: ``free`` (moved the whole way), ``border`` (stopped by the
    border), ``wall`` (stopped by the middle wall: its faces, the door's edges or a closed door's
    barrier), ``door`` (changed side, through the door).

    Args:
        before, after: float ``[..., 2]`` positions before and after the step.
        intended: float ``[..., 2]``, the displacement it tried (``clip(a) + eps``).
        layouts: long ``[..., 2]``, each step's layout.
    """
    stopped = torch.linalg.vector_norm(after - (before + intended), dim=-1) > COLLISION_MARGIN / 2
    at_wall = (after[..., 0] - layouts[..., 0].to(after.dtype)).abs() <= _HALF_WALL + 0.01
    kind = torch.where(stopped, torch.where(at_wall, 2, 1), 0)
    crossed = side_of_wall(before, layouts) != side_of_wall(after, layouts)
    return torch.where(crossed, 3, kind)


def _first_contact(
    p: torch.Tensor, d: torch.Tensor, boxes: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Slab test against closed boxes.

    Returns the smallest ``t >= 0`` at which ``p + t d`` touches a box (inf if none) and the speed
    ``|d|`` along the normal of the face it touches.
    """
    p, d = p[..., None, :], d[..., None, :]  # [B, 1, 2] against boxes [B, K, 4]
    lo, hi = boxes[..., :2], boxes[..., 2:]
    moving = d != 0
    safe_d = torch.where(moving, d, torch.ones_like(d))
    t1, t2 = (lo - p) / safe_d, (hi - p) / safe_d
    inside_slab = (p >= lo) & (p <= hi)
    t_near = torch.where(moving, torch.minimum(t1, t2), torch.where(inside_slab, -_FAR, _FAR))
    t_far = torch.where(moving, torch.maximum(t1, t2), torch.where(inside_slab, _FAR, -_FAR))
    t_enter, axis = t_near.max(-1)  # the last slab entered is the contacted face's normal
    t_exit = t_far.min(-1).values
    hit = (t_enter <= t_exit) & (t_exit >= 0)
    t_enter = torch.where(hit, t_enter.clamp_min(0.0), torch.full_like(t_enter, math.inf))
    t_min, box = t_enter.min(-1)
    speed = d.abs().expand_as(t_near).gather(-1, axis[..., None]).squeeze(-1)  # [B, K]
    return t_min, speed.gather(-1, box[..., None]).squeeze(-1)


def door_corners(layouts: torch.Tensor) -> torch.Tensor:
    """The four corners of the door opening ``float [..., 4, 2]`` (the only bends of a shortest path)."""
    wx = layouts[..., 0].float()
    dy = layouts[..., 1].float()
    xs = torch.stack([wx - _HALF_WALL, wx + _HALF_WALL], -1)
    ys = torch.stack([dy - _HALF_DOOR, dy + _HALF_DOOR], -1)
    return torch.stack(torch.broadcast_tensors(xs[..., :, None], ys[..., None, :]), -1).flatten(
        -3, -2
    )


def geodesic_distance(p: torch.Tensor, q: torch.Tensor, layouts: torch.Tensor) -> torch.Tensor:
    """Length of the shortest obstacle-free path from ``p`` to ``q`` (around the wall, through the door).

    Exact for the arena: a shortest path bends only at the door corners, so it is found by
    Floyd-Warshall on the visibility graph of ``{p, q}`` and the four corners.

    Args:
        p, q: float [..., 2] free positions; layouts: long [..., 2]; all broadcast together.

    Returns:
        float [...] path lengths in pixels.
    """
    p, q, layouts = torch.broadcast_tensors(p.float(), q.float(), layouts)
    shape = p.shape[:-1]
    p, q, layouts = p.reshape(-1, 2), q.reshape(-1, 2), layouts.reshape(-1, 2)
    nodes = torch.cat([p[:, None], q[:, None], door_corners(layouts)], dim=1)  # [N, 6, 2]
    n, k = nodes.shape[:2]
    a = nodes[:, :, None].expand(n, k, k, 2).reshape(-1, 2)
    b = nodes[:, None, :].expand(n, k, k, 2).reshape(-1, 2)
    boxes = obstacle_boxes(layouts)[:, 4:]  # the two wall pieces; the arena itself is convex
    eps = 1e-4  # segments may graze a face or a corner
    boxes = boxes + torch.tensor([eps, eps, -eps, -eps], device=boxes.device)
    boxes = boxes[:, None].expand(n, k * k, 2, 4).reshape(-1, 2, 4)
    t_hit, _ = _first_contact(a, b - a, boxes)
    dist = torch.linalg.vector_norm(b - a, dim=-1)
    dist = torch.where(t_hit > 1.0, dist, torch.full_like(dist, math.inf)).reshape(n, k, k)
    for m in range(k):
        dist = torch.minimum(dist, dist[:, :, m : m + 1] + dist[:, m : m + 1, :])
    return dist[:, 0, 1].reshape(shape)


# --------------------------------------------------------------------------------------------
# Rendering
# --------------------------------------------------------------------------------------------
_PATCH = (
    11  # pixels farther than 4.6 px from the agent round to 0 (255 exp(-d^2 / 2 sigma^2) < 0.5)
)
_PATCH_OFFSETS = torch.arange(_PATCH)
_WALL_TABLES: dict[torch.device, torch.Tensor] = {}


def render_walls(layouts: torch.Tensor) -> torch.Tensor:
    """Wall channel ``uint8 [..., 64, 64]``: 255 on the border and on the wall outside the door."""
    idx = torch.arange(SIZE, device=layouts.device)
    wx = layouts[..., 0, None]
    dy = layouts[..., 1, None]
    wall_cols = (idx - wx).abs() <= WALL_THICKNESS // 2  # [..., W]
    wall_rows = (idx - dy).abs() > DOOR_HEIGHT // 2  # [..., H]
    wall = wall_rows[..., :, None] & wall_cols[..., None, :]
    border = (idx == 0) | (idx == SIZE - 1)
    wall = wall | border[:, None] | border[None, :]
    return wall.to(torch.uint8) * 255


def _wall_table(device: torch.device) -> torch.Tensor:
    """All ``24 * 44`` possible wall channels, ``uint8 [L, 64, 64]`` (4 MiB, built once per
    device)."""
    if device not in _WALL_TABLES:
        _WALL_TABLES[device] = render_walls(all_layouts().to(device))
    return _WALL_TABLES[device]


def _layout_index(layouts: torch.Tensor) -> torch.Tensor:
    n_door = DOOR_Y_RANGE[1] - DOOR_Y_RANGE[0]
    return (layouts[..., 0] - WALL_X_RANGE[0]) * n_door + (layouts[..., 1] - DOOR_Y_RANGE[0])


def render(
    positions: torch.Tensor,
    layouts: torch.Tensor,
    out: torch.Tensor | None = None,
    chunk_size: int = 8192,
) -> torch.Tensor:
    """Render observations for a batch of agents.

    Args:
        positions: float [B, 2] agent positions (x, y) in pixels.
        layouts: long [B, 2] ``(wall_x, door_y)``.
        out: optional preallocated uint8 [B, 2, 64, 64] buffer.
        chunk_size: frames rendered per vectorised chunk (bounds temporary memory).

    Returns:
        uint8 [B, 2, 64, 64] on ``positions``' device: channel 0 the agent as a Gaussian blob
        ``round(255 exp(-||pixel - p||^2 / (2 sigma^2)))`` with sigma ``BLOB_SIGMA``, indexed
        ``img[y, x]``; channel 1 the walls. Only the 11 x 11 window around the agent can be
        non-zero, so only that window is computed.
    """
    if positions.dim() != 2 or positions.shape[-1] != 2:
        raise ValueError(f"positions must have shape [B, 2], got {list(positions.shape)}")
    n = positions.shape[0]
    if layouts.shape != (n, 2):
        raise ValueError(f"layouts must have shape [{n}, 2], got {list(layouts.shape)}")
    layouts = check_layouts(layouts).to(positions.device)
    if out is None:
        out = torch.empty(n, 2, SIZE, SIZE, dtype=torch.uint8, device=positions.device)
    table = _wall_table(positions.device)
    offsets = _PATCH_OFFSETS.to(positions.device)
    half = torch.tensor(0.5, device=positions.device)
    scale = -0.5 / BLOB_SIGMA**2
    for s in range(0, n, chunk_size):
        p = positions[s : s + chunk_size].float()
        o = out[s : s + chunk_size]
        # top-left corner of the window, shifted inside the image
        corner = (p.floor().long() - _PATCH // 2).clamp(0, SIZE - _PATCH)  # [b, 2] (x, y)
        cols = corner[:, 0:1] + offsets  # [b, P]
        rows = corner[:, 1:2] + offsets
        gx = torch.exp(scale * (cols - p[:, 0:1]) ** 2)
        gy = torch.exp(scale * (rows - p[:, 1:2]) ** 2).mul_(255.0)
        patch = torch.baddbmm(half, gy[:, :, None], gx[:, None, :])  # rounds on cast
        flat = (rows[:, :, None] * SIZE + cols[:, None, :]).reshape(len(p), -1)
        blob = o[:, 0].view(len(p), -1)
        blob.zero_()
        blob.scatter_(1, flat, patch.reshape(len(p), -1).to(torch.uint8))
        torch.index_select(table, 0, _layout_index(layouts[s : s + chunk_size]), out=o[:, 1])
    return out


# --------------------------------------------------------------------------------------------
# Goal-reaching task
# --------------------------------------------------------------------------------------------
TASK_MARGIN = 2 * BLOB_SIGMA  # keep starts and goals this far from any wall


def sample_start_goal(
    layouts: torch.Tensor, generator: torch.Generator | None = None, margin: float = TASK_MARGIN
) -> tuple[torch.Tensor, torch.Tensor]:
    """Sample a start and a goal on opposite sides of the wall (sides swapped with p = 0.5).

    Both are uniform in their room, at least ``margin`` from the border and the wall.

    Returns:
        ``(start, goal)``: float [B, 2] each.
    """
    n = layouts.shape[0]
    wx = layouts[:, 0].float()
    u = torch.rand(n, 4, generator=generator)
    left_lo, left_hi = FREE_LO + margin, wx - _HALF_WALL - margin
    right_lo, right_hi = wx + _HALF_WALL + margin, torch.full_like(wx, FREE_HI - margin)
    y_lo, y_hi = FREE_LO + margin, FREE_HI - margin
    left = torch.stack(
        [left_lo + u[:, 0] * (left_hi - left_lo), y_lo + u[:, 1] * (y_hi - y_lo)], -1
    )
    right = torch.stack(
        [right_lo + u[:, 2] * (right_hi - right_lo), y_lo + u[:, 3] * (y_hi - y_lo)], -1
    )
    swap = torch.rand(n, generator=generator) < 0.5
    start = torch.where(swap[:, None], right, left)
    goal = torch.where(swap[:, None], left, right)
    return start, goal


def sample_free_positions(
    layouts: torch.Tensor, generator: torch.Generator | None = None, margin: float = 0.0
) -> torch.Tensor:
    """Uniform positions ``float [B, 2]`` in the free space, ``margin`` away from every wall."""
    n = layouts.shape[0]
    out = torch.empty(n, 2)
    todo = torch.arange(n)
    while todo.numel():
        cand = (
            FREE_LO
            + margin
            + torch.rand(todo.numel(), 2, generator=generator) * (FREE_HI - FREE_LO - 2 * margin)
        )
        wx = layouts[todo, 0].float()
        dy = layouts[todo, 1].float()
        in_wall_x = (cand[:, 0] - wx).abs() <= _HALF_WALL + margin
        in_door = (cand[:, 1] - dy).abs() < _HALF_DOOR - margin
        ok = ~in_wall_x | in_door
        out[todo[ok]] = cand[ok]
        todo = todo[~ok]
    return out


def is_success(
    positions: torch.Tensor, goals: torch.Tensor, threshold: float = 1.41
) -> torch.Tensor:
    """``bool [...]``: ``||position - goal|| < threshold`` (PLDM: MSE < 1, i.e. 1.41 px)."""
    return torch.linalg.vector_norm(positions - goals, dim=-1) < threshold
