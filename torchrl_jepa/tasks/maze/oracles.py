"""Oracle world models and costs of the PointMaze task, for the planning attribution ladder.

The oracle latent of an observation is ``(x, y, vx, vy, G[24], open[16])`` (:data:`STATE_DIM`):
the ball's world position read back from the frame, its velocity, the layout read from the
frame (``open``, row-major over the 4×4 interior cells) and ``G``, the shortest-path lengths from
every *portal* (the midpoint of an edge between two open neighbouring cells) to the ball's
position, used when the observation is a goal.

* :func:`read_maze_state` — the oracle "encoder": ``(pixels, velocity) -> latent``;
* :class:`TrueMazeDynamics` — the ball's exact free-space step (the env's target-velocity
  control, :meth:`~torchrl_jepa.tasks.maze.env.MazeEnv.free_space_step`) with walls as axis-wise sliding contacts;
* :class:`MazeGeodesicCost` — the shortest path to the goal through the doorways' midpoints
  (straight inside the goal's cell): the true geodesic along a corridor, an upper bound of it
  (by at most a few tenths of a cell) where the best path would cut a doorway's corner;
* :class:`MazeDiscountedValueCost` — the optimal discounted value of the reaching cost;
* :class:`LearnedMazeDistanceTable` — a learned ``d(E(render(s), v), E(render(g), 0))`` on true
  states: the latents of a position grid per layout, bilinear, plus the encoder's (affine,
  checked) velocity term — or, for an encoder not affine in the velocity (the spatial one), a
  grid over position and velocity, quadrilinear — so it is affordable inside MPPI.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from torchrl_jepa.envs.latent import project_actions
from torchrl_jepa.tasks.maze import layouts as maze
from torchrl_jepa.tasks.maze.env import IMAGE_SIZE, MazeEnv, to_pixel
from torchrl_jepa.tasks.oracles import check_discount, discounted_cost

STATE_DIM = 44  # (x, y, vx, vy, G[24], open[16])
GEO = slice(4, 28)
OPEN = slice(28, 44)
FAR = 1e3  # G of a closed or unreachable portal
OFF_MAP = 100.0  # extra cost of a position outside the open cells
# the affinity check's tolerance: fp32 encoders are affine to ~1e-7, bf16 autocast ones only to
# their rounding (~6e-3 measured); a velocity through a nonlinearity errs by ~1
FP32_AFFINE_RTOL, BF16_AFFINE_RTOL = 1e-3, 5e-2
# the corners of a cell of the (x, y, vx, vy) grid: True where the corner takes the upper index
_CORNERS = torch.tensor(
    [[(c >> axis) & 1 for axis in range(4)] for c in range(16)], dtype=torch.bool
)

PORTALS = [((r, c), (r, c + 1)) for r in range(maze.GRID) for c in range(maze.GRID - 1)] + [
    ((r, c), (r + 1, c)) for r in range(maze.GRID - 1) for c in range(maze.GRID)
]
MIDPOINTS = np.array([(maze.cell_center(a) + maze.cell_center(b)) / 2 for a, b in PORTALS])


def _cell_sides() -> np.ndarray:
    """The portals on the (up to) 4 sides of each cell, int [16, 4], -1 padded."""
    sides = np.full((maze.GRID**2, 4), -1)
    for p, cells in enumerate(PORTALS):
        for r, c in cells:
            k = r * maze.GRID + c
            sides[k, int(np.argmax(sides[k] < 0))] = p
    return sides


SIDES = _cell_sides()


def portal_geodesic(cells: np.ndarray, goal: np.ndarray) -> np.ndarray:
    """Dijkstra over portal midpoints from ``goal [2]`` in layout ``cells bool [4, 4]``.

    Returns float [24]: the path length from each portal to the goal (:data:`FAR` where the
    portal is closed or cannot reach it).
    """
    open_p = np.array([cells[a] and cells[b] for a, b in PORTALS])
    dist = np.full(len(PORTALS), np.inf)
    gcell = tuple(maze.cell_of(goal))
    for p, (a, b) in enumerate(PORTALS):
        if open_p[p] and gcell in (a, b):
            dist[p] = np.linalg.norm(MIDPOINTS[p] - goal)
    done = np.zeros(len(PORTALS), dtype=bool)
    while True:
        cand = np.where(done | ~np.isfinite(dist), np.inf, dist)
        p = int(np.argmin(cand))
        if not np.isfinite(cand[p]):
            break
        done[p] = True
        for q, (a, b) in enumerate(PORTALS):
            if open_p[q] and not done[q] and {a, b} & set(PORTALS[p]):
                dist[q] = min(dist[q], dist[p] + np.linalg.norm(MIDPOINTS[p] - MIDPOINTS[q]))
    return np.where(np.isfinite(dist), dist, FAR)


def pixels_to_position(pixels: torch.Tensor) -> np.ndarray:
    """World ``(x, y)`` [N, 2] of the green ball's centroid in ``pixels uint8 [N, 3, 64, 64]``."""
    f = pixels.numpy().astype(int)
    mask = (f[:, 1] - f[:, 0] > 30) & (f[:, 1] - f[:, 2] > 30)
    count = mask.sum((1, 2))
    if not (count > 0).all():
        raise ValueError(f"no ball in frame(s) {np.flatnonzero(count == 0).tolist()}")
    grid = np.arange(IMAGE_SIZE)
    col = (mask.sum(1) * grid).sum(1) / count
    row = (mask.sum(2) * grid).sum(1) / count
    scale = IMAGE_SIZE / maze.MAP_SIZE
    return np.stack([(col + 0.5) / scale - maze.HALF, maze.HALF - (row + 0.5) / scale], -1)


def pixels_to_layout(pixels: torch.Tensor) -> np.ndarray:
    """The layout bool [N, 4, 4] of ``pixels uint8 [N, 3, 64, 64]`` (walls render orange)."""
    cells = np.argwhere(np.ones((maze.GRID, maze.GRID)))
    centres = np.round(to_pixel(maze.cell_center(cells))).astype(int)
    red = pixels[:, 0, centres[:, 1], centres[:, 0]].numpy()
    return (red <= 150).reshape(-1, maze.GRID, maze.GRID)


@torch.no_grad()
def read_maze_state(pixels: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
    """The oracle encoder: ``pixels uint8 [N, 3, 64, 64], velocity [N, 2] -> float [N, 44]``."""
    if pixels.ndim != 4 or tuple(pixels.shape[1:]) != (3, IMAGE_SIZE, IMAGE_SIZE):
        raise ValueError(f"pixels must have shape [N, 3, 64, 64], got {list(pixels.shape)}")
    if tuple(velocity.shape) != (len(pixels), 2):
        raise ValueError(f"velocity must have shape [{len(pixels)}, 2], got {list(velocity.shape)}")
    pos, cells = pixels_to_position(pixels.cpu()), pixels_to_layout(pixels.cpu())
    geo = np.stack([portal_geodesic(c, p) for c, p in zip(cells, pos, strict=True)])
    parts = [pos, velocity.double().cpu().numpy(), geo, cells.reshape(len(pixels), -1)]
    return torch.from_numpy(np.concatenate(parts, -1)).float()


def _in_wall(xy: torch.Tensor, open_cells: torch.Tensor) -> torch.Tensor:
    """bool [...]: the point ``xy [..., 2]`` lies in a wall cell or outside the interior."""
    col = torch.floor(xy[..., 0] + maze.HALF).long() - 1
    row = torch.floor(maze.HALF - xy[..., 1]).long() - 1
    inside = (row >= 0) & (row < maze.GRID) & (col >= 0) & (col < maze.GRID)
    k = (row.clamp(0, maze.GRID - 1) * maze.GRID + col.clamp(0, maze.GRID - 1))[..., None]
    return ~(inside & torch.gather(open_cells, -1, k)[..., 0])


def position_is_free(xy: torch.Tensor, open_cells: torch.Tensor, radius: float) -> torch.Tensor:
    """bool [...]: the square of half-side ``radius`` around ``xy [..., 2]`` lies in open cells
    (``open_cells bool [..., 16]``, row-major), as :func:`torchrl_jepa.tasks.maze.layouts.is_free`."""
    free = torch.ones(xy.shape[:-1], dtype=torch.bool, device=xy.device)
    for dx in (-radius, radius):
        for dy in (-radius, radius):
            free &= ~_in_wall(xy + xy.new_tensor([dx, dy]), open_cells)
    return free


class TrueMazeDynamics(nn.Module):
    """The ball's step on oracle latents ``[N, 44]``: exact in free space, walls as contacts.

    Free space: ``x' = x + alpha v + beta a`` and ``v' = a`` (``a`` projected onto the
    ``max_speed`` disc), the env's constant-command control. Walls, per axis (x, then y), as
    MuJoCo's contacts to first order: a step that would take the ball's leading edge into a wall
    cell stops it at the wall's face and zeroes that velocity component. MuJoCo's contacts are
    soft (the ball may sink a few hundredths into a wall), so the ball's span across the motion
    is narrowed by ``tolerance``. Against MuJoCo on random actions
    (``benchmarks/maze_oracle_dynamics.py``): one-step position
    error 0.002 on average, 30-step open-loop rollouts 0.01 (max ~0.1, at corners). The goal
    part of the latent is passed through.
    """

    def __init__(
        self,
        max_speed: float,
        alpha: float,
        beta: float,
        radius: float = maze.AGENT_RADIUS,
        tolerance: float = 0.05,
    ):
        super().__init__()
        self.max_speed, self.alpha, self.beta = float(max_speed), float(alpha), float(beta)
        self.radius, self.tolerance = float(radius), float(tolerance)

    def _edge_blocked(self, pos, axis: int, edge, open_cells) -> torch.Tensor:
        """bool [...]: the leading edge at coordinate ``edge`` on ``axis`` meets a wall cell
        anywhere across the ball (its other coordinate ± radius - tolerance)."""
        span = self.radius - self.tolerance
        blocked = torch.zeros_like(edge, dtype=torch.bool)
        for side in (-span, span):
            point = pos.clone()
            point[..., axis] = edge
            point[..., 1 - axis] = pos[..., 1 - axis] + side
            blocked |= _in_wall(point, open_cells)
        return blocked

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        a = project_actions(action.to(z.dtype), self.max_speed)
        vel = z[..., 2:4]
        open_cells = z[..., OPEN] > 0.5
        pos, new_vel = z[..., :2].clone(), a.clone()
        r, eps = self.radius, 1e-4
        for axis in (0, 1):
            x, v, target = pos[..., axis].clone(), vel[..., axis], a[..., axis]
            step = self.alpha * v + self.beta * target
            sign = torch.where(step >= 0, 1.0, -1.0).to(x.dtype)
            edge = x + step + sign * r
            blocked = self._edge_blocked(pos, axis, edge, open_cells)
            face = torch.where(sign > 0, torch.floor(edge), torch.ceil(edge))
            # stop at the face, but never behind the start (a ball sunk into a wall stays)
            travel = (sign * (face - sign * (r + eps) - x)).clamp(min=0) * sign
            travel = torch.where(sign > 0, torch.minimum(travel, step), torch.maximum(travel, step))
            pos[..., axis] = x + torch.where(blocked, travel, step)
            new_vel[..., axis] = torch.where(blocked, torch.zeros_like(target), target)
        return torch.cat([pos, new_vel, z[..., 4:]], -1)


class MazeGeodesicCost(nn.Module):
    """Path length from ``z``'s position to the goal ``g``'s through the portals' midpoints:
    straight inside the goal's cell, else via the best portal of ``z``'s cell (the goal latent
    carries ``G``). Continuous, with no local minimum but the goal; a position outside the open
    cells costs ``OFF_MAP +`` the straight distance."""

    def __init__(self):
        super().__init__()
        self.register_buffer("mid", torch.tensor(MIDPOINTS, dtype=torch.float32))
        self.register_buffer("sides", torch.tensor(SIDES))

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        p, gp = z[..., :2], g[..., :2]
        geo, open_cells = g[..., GEO], g[..., OPEN] > 0.5
        straight = torch.linalg.vector_norm(p - gp, dim=-1)
        col = torch.floor(p[..., 0] + maze.HALF).long() - 1
        row = torch.floor(maze.HALF - p[..., 1]).long() - 1
        inside = (row >= 0) & (row < maze.GRID) & (col >= 0) & (col < maze.GRID)
        k = (row.clamp(0, maze.GRID - 1) * maze.GRID + col.clamp(0, maze.GRID - 1))[..., None]
        free = inside & torch.gather(open_cells.expand(*k.shape[:-1], 16), -1, k)[..., 0]
        g_col = torch.floor(gp[..., 0] + maze.HALF).long() - 1
        g_row = torch.floor(maze.HALF - gp[..., 1]).long() - 1
        side = self.sides[k[..., 0]]  # [..., 4]
        via = torch.gather(geo.expand(*side.shape[:-1], 24), -1, side.clamp_min(0))
        via = via + torch.linalg.vector_norm(p[..., None, :] - self.mid[side.clamp_min(0)], dim=-1)
        via = torch.where(side >= 0, via, torch.inf).amin(-1)
        d = torch.where(k[..., 0] == g_row * maze.GRID + g_col, straight, via)
        return torch.where(free, d, OFF_MAP + straight)


class MazeDiscountedValueCost(MazeGeodesicCost):
    """``-V*(s, g) = (1 - γ^(d/ℓ)) / (1 - γ)`` with d the maze geodesic and ℓ the mean step
    length (world units); it saturates at ``1 / (1 - γ)`` as a learned value of discount γ does."""

    def __init__(self, gamma: float, step_length: float):
        super().__init__()
        self.gamma, self.step_length = check_discount(gamma, step_length)

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return discounted_cost(super().forward(z, g), self.gamma, self.step_length)


def render_positions(cells: np.ndarray, positions: np.ndarray) -> torch.Tensor:
    """uint8 [N, 3, 64, 64]: the frames of the ball at rest at ``positions [N, 2]`` in ``cells``."""
    env = MazeEnv(cells)
    try:
        frames = [env.frame_at(p) for p in positions]
    finally:
        env.close()
    return torch.from_numpy(np.stack(frames))


class LearnedMazeDistanceTable(nn.Module):
    """A learned distance on true states, ``d(E(render(s), v_s), E(render(g), 0))``.

    For each layout the frames of a position grid (``grid_step`` world units over the 4×4
    interior) are encoded once at rest; a state's latent is their bilinear interpolation at its
    position plus ``J v``, the encoder's velocity term. That needs an encoder affine in the
    velocity (:class:`~torchrl_jepa.models.encoders.StateEncoder` is: the velocity enters the
    final Linear), checked on the first table to ``affine_rtol`` of the latents' largest
    magnitude. An encoder that is not (:class:`~torchrl_jepa.models.spatial.SpatialEncoder`: the
    velocity enters a ResBlock) raises a ``ValueError`` unless ``velocity_step`` is given: then
    the frames of a ``velocity_grid_step`` position grid are encoded at every velocity of a
    ``velocity_step`` grid over ``[-max_speed, max_speed]²`` and a state's latent is the
    quadrilinear interpolation (velocities clamped to the grid); :attr:`velocity_mode` says which
    (``"affine"`` / ``"grid"``). Goals are encoded exactly from their own frame.

    Args:
        encode: ``(pixels uint8 [N, 3, 64, 64], velocity [N, 2]) -> z [N, D]``.
        distance: the learned planning distance ``(z_s [..., D], z_g [..., D]) -> [...]``.
        grid_step: spacing of the position grid (world units; 0.1 ≈ one pixel).
        render: ``(cells bool [4, 4], positions [N, 2]) -> pixels`` (default: the MuJoCo env).
        affine_rtol: tolerance of the affinity check. fp32 encoders are affine to ~1e-7; a bf16
            autocast encoder only to its rounding (~6e-3 measured): pass ``BF16_AFFINE_RTOL`` for one (a
            velocity through a nonlinearity, e.g. ``v**2``, errs by ~1).
        velocity_step: None (an encoder not affine in the velocity is refused), or the spacing of
            the velocity grid used for one.
        velocity_grid_step: the position grid's spacing when the velocity is tabulated (coarser
            than ``grid_step``: the table holds ``(4 / step + 1)² (2 max_speed / velocity_step +
            1)²`` latents per layout).
        max_speed: the velocity grid's bound per axis (the Maze's target-speed bound, 5).
    """

    def __init__(
        self,
        encode: Callable,
        distance: Callable,
        grid_step: float = 0.1,
        render: Callable = render_positions,
        affine_rtol: float = FP32_AFFINE_RTOL,
        velocity_step: float | None = None,
        velocity_grid_step: float = 0.25,
        max_speed: float = 5.0,
    ):
        super().__init__()
        for name, value in (
            ("grid_step", grid_step),
            ("affine_rtol", affine_rtol),
            ("velocity_step", 1.0 if velocity_step is None else velocity_step),
            ("velocity_grid_step", velocity_grid_step),
            ("max_speed", max_speed),
        ):
            if value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        self.affine_rtol = float(affine_rtol)
        self.encode, self.distance, self.render = encode, distance, render
        self.velocity_step = velocity_step
        self.velocity_grid_step = float(velocity_grid_step)
        self.max_speed = float(max_speed)
        self.velocity_mode: str | None = None  # "affine" / "grid", set by the first table
        self._set_coords(float(grid_step))  # grid_step; velocity_grid_step in the grid mode
        self.velocity_coords = torch.arange(-max_speed, max_speed + 1e-6, velocity_step or 1.0)
        self._grids: dict[bytes, torch.Tensor] = {}
        self._goals: dict[tuple, torch.Tensor] = {}
        self._velocity_term: torch.Tensor | None = None  # J^T [2, D]

    def _set_coords(self, step: float) -> None:
        half = maze.GRID / 2
        self.coords = torch.arange(-half, half + 1e-6, step)
        self.grid_step = step

    def _encode(self, pixels: torch.Tensor, velocity: torch.Tensor) -> torch.Tensor:
        out = [
            self.encode(pixels[i : i + 1024], velocity[i : i + 1024]).float().cpu()
            for i in range(0, len(pixels), 1024)
        ]
        return torch.cat(out)

    def _check_affine(self, pixels: torch.Tensor) -> torch.Tensor | None:
        """``J^T [2, D]`` from two frames, after checking ``E(p, v) = E(p, 0) + J v``; None for
        an encoder that is not affine when ``velocity_step`` allows a velocity grid."""
        frames = pixels[[0, -1]].repeat_interleave(4, 0)
        gen = torch.Generator().manual_seed(0)
        velocity = torch.zeros(8, 2)
        velocity[1::4, 0] = velocity[2::4, 1] = 1.0
        velocity[3::4] = torch.randn(2, 2, generator=gen) * 3
        z = self._encode(frames, velocity).reshape(2, 4, -1)
        jac = z[:, 1:3] - z[:, :1]  # [2 frames, 2 axes, D]
        predicted = z[:, 0] + torch.einsum("fa,fad->fd", velocity[3::4], jac)
        scale = z.abs().amax().clamp_min(1e-6)
        error = max((predicted - z[:, 3]).abs().amax(), (jac[0] - jac[1]).abs().amax()) / scale
        if error > self.affine_rtol and self.velocity_step is not None:
            return None
        if error > self.affine_rtol:
            raise ValueError(
                "the learned-distance table needs an encoder affine in the velocity "
                f"(E(p, v) = E(p, 0) + J v); this encoder is not: relative error {float(error):.2g}"
                f" > affine_rtol {self.affine_rtol:g} (a bf16 encoder needs ~{BF16_AFFINE_RTOL:g};"
                " velocity_step tabulates the velocity instead)"
            )
        return jac[0]

    def _choose_velocity_mode(self, cells: np.ndarray) -> None:
        """Check the encoder's affinity on two frames of ``cells`` and pick the table's mode."""
        centers = np.stack([maze.cell_center(c) for c in np.argwhere(cells)[[0, -1]]])
        self._velocity_term = self._check_affine(self.render(cells, centers))
        self.velocity_mode = "affine" if self._velocity_term is not None else "grid"
        if self.velocity_mode == "grid":
            self._set_coords(self.velocity_grid_step)

    def _grid(self, open_cells: torch.Tensor) -> torch.Tensor:
        """float [G, G, D] (or [G, G, V, V, D] with the velocity grid): the latents of the grid
        ``(x_i, y_j[, vx_k, vy_l])`` of a layout (at rest when the velocity is affine)."""
        key = open_cells.bool().numpy().tobytes()
        if key not in self._grids:
            cells = open_cells.bool().reshape(maze.GRID, maze.GRID).numpy()
            if self.velocity_mode is None:
                self._choose_velocity_mode(cells)
            xx, yy = torch.meshgrid(self.coords, self.coords, indexing="ij")
            grid = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)
            # only the points of (the closure of) open cells: a free ball's bilinear neighbours
            points = grid.double().numpy()
            near = np.zeros(len(points), dtype=bool)
            for corner in ((-1e-3, -1e-3), (-1e-3, 1e-3), (1e-3, -1e-3), (1e-3, 1e-3)):
                near |= maze.is_free(points + np.array(corner), cells)
            near = torch.from_numpy(near)
            pixels = self.render(cells, grid[near].double().numpy())
            g = len(self.coords)
            if self.velocity_mode == "affine":
                z = self._encode(pixels, torch.zeros(len(pixels), 2))
                table = torch.zeros(len(grid), z.shape[-1])
                table[near] = z
                self._grids[key] = table.reshape(g, g, -1)
            else:
                vx, vy = torch.meshgrid(self.velocity_coords, self.velocity_coords, indexing="ij")
                velocity = torch.stack([vx.reshape(-1), vy.reshape(-1)], -1)  # [V*V, 2]
                m = len(velocity)
                z = self._encode(pixels.repeat_interleave(m, 0), velocity.repeat(len(pixels), 1))
                table = torch.zeros(len(grid), m, z.shape[-1])
                table[near] = z.reshape(len(pixels), m, -1)
                v = len(self.velocity_coords)
                self._grids[key] = table.reshape(g, g, v, v, -1)
        return self._grids[key]

    def _goal(self, goal: torch.Tensor) -> torch.Tensor:
        """float [1, D]: the exact latent of the goal frame (at rest)."""
        key = tuple(goal[:2].tolist()) + tuple(goal[OPEN].bool().tolist())
        if key not in self._goals:
            cells = goal[OPEN].bool().reshape(maze.GRID, maze.GRID).numpy()
            pixels = self.render(cells, goal[:2].double().numpy()[None])
            self._goals[key] = self._encode(pixels, torch.zeros(1, 2))
        return self._goals[key]

    @staticmethod
    def _corners(x: torch.Tensor, coords: torch.Tensor, step: float):
        """Per axis of ``x [N, A]``: the lower / upper grid index ``[N, A]`` and the weight of
        the upper one ``[N, A]`` (clamped to the grid)."""
        n = len(coords)
        u = ((x - coords[0]) / step).clamp(0, n - 1 - 1e-6)
        i0 = u.floor().long()
        return i0, (i0 + 1).clamp_max(n - 1), u - i0

    def latent(self, z: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
        """The learned latent [N, D] of oracle states ``z [N, 44]`` of one layout."""
        lo, hi, f = self._corners(z[:, :2], self.coords, self.grid_step)
        if self.velocity_mode == "affine":
            x0, y0, x1, y1, fx, fy = lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1], f[:, :1], f[:, 1:]
            top = grid[x0, y0] * (1 - fx) + grid[x1, y0] * fx
            bottom = grid[x0, y1] * (1 - fx) + grid[x1, y1] * fx
            return top * (1 - fy) + bottom * fy + z[:, 2:4] @ self._velocity_term
        step = float(self.velocity_coords[1] - self.velocity_coords[0])
        vlo, vhi, vf = self._corners(z[:, 2:4], self.velocity_coords, step)
        lo, hi, f = torch.cat([lo, vlo], 1), torch.cat([hi, vhi], 1), torch.cat([f, vf], 1)
        out = torch.zeros(len(z), grid.shape[-1])
        for upper in _CORNERS:  # the 2**4 corners of the cell of (x, y, vx, vy)
            i = torch.where(upper, hi, lo)
            weight = torch.where(upper, f, 1 - f).prod(1, keepdim=True)
            out += weight * grid[i[:, 0], i[:, 1], i[:, 2], i[:, 3]]
        return out

    @torch.no_grad()
    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        z, g = torch.broadcast_tensors(z, g)
        shape = z.shape[:-1]
        z, g = z.reshape(-1, z.shape[-1]).float(), g.reshape(-1, g.shape[-1]).float()
        keys = torch.cat([g[:, :2], g[:, OPEN]], -1)
        goals, inverse = torch.unique(keys, dim=0, return_inverse=True)
        out = torch.empty(len(z))
        for k in range(len(goals)):
            rows = inverse == k
            goal = g[rows][0]
            grid = self._grid(goal[OPEN] > 0.5)
            out[rows] = self.distance(self.latent(z[rows], grid), self._goal(goal)).float().cpu()
        return out.reshape(shape)

    @torch.no_grad()
    def interpolation_error(
        self, cells: torch.Tensor, goal: torch.Tensor, num: int = 200, seed: int = 0
    ) -> dict[str, float]:
        """Mean and max ``|table - exact|`` at ``num`` random free positions with random
        velocities (|v| ≤ 5) in layout ``cells bool [4, 4]``, against ``goal [2]``, and the mean
        exact distance (the scale to read them against)."""
        rng = np.random.default_rng(seed)
        c = cells.bool().numpy()
        open_idx = np.argwhere(c)
        picks = rng.integers(len(open_idx), size=num)
        pos = np.stack([maze.sample_position_in_cell(open_idx[i], rng, margin=0.1) for i in picks])
        vel = torch.from_numpy(rng.uniform(-3.5, 3.5, (num, 2))).float()
        gz = torch.cat([torch.as_tensor(goal).float(), torch.zeros(26), cells.reshape(-1).float()])
        state = torch.cat([torch.from_numpy(pos).float(), vel, gz[4:].expand(num, -1)], -1)
        approx = self(state, gz.expand(num, -1))
        exact = self.distance(self._encode(self.render(c, pos), vel), self._goal(gz)).float()
        err = (approx - exact).abs()
        return {
            "mean_abs_error": float(err.mean()),
            "max_abs_error": float(err.max()),
            "mean_distance": float(exact.mean()),
            "positions": num,
            "velocity": self.velocity_mode,
            "velocity_step": self.velocity_step if self.velocity_mode == "grid" else None,
        }
