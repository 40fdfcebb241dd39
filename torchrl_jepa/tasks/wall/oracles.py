"""Oracle world models and costs of the Wall task, for the planning attribution ladder.

Each piece replaces one learned part of the planner's loop by the truth, so that the success
drops between rungs say what holds success back (``recipes/diagnose_planning.py``):

* :func:`read_wall_state` — an oracle "encoder": pixels -> ``(x, y, wall_x, door_y, c2g_0..3)``,
  the agent position read back from the frame, the layout, and the true shortest-path lengths
  from the four door corners to this position (used when the frame is a goal);
* :class:`TrueWallDynamics` — the real simulator (:func:`~torchrl_jepa.tasks.wall.sim.step_positions`)
  on those latents;
* :class:`GeodesicCost` — the true shortest-path distance to the goal;
* :class:`DiscountedValueCost` — the optimal discounted value of the reaching cost for a
  discount γ, ``(1 - γ^(d/ℓ)) / (1 - γ)`` (d the shortest path, ℓ the mean step length);
* :class:`LearnedDistanceTable` — a learned ``d(E(render(s)), E(g))`` on true states, looked up
  in a per-goal table over a position grid (bilinear), so it is affordable inside MPPI.

These are the deterministic, door-open world's. On a noisy Wall (``task.noise`` σ > 0) the
ladder runs them on M noise particles (:mod:`~torchrl_jepa.tasks.wall.particles`), so that MPPI
minimises the expected cost over the step noise, not the cost of the mean path. A door that may
be closed (``task.door_closed`` p) is left out: it is unseen and drawn per episode, and behind a
closed one a cross-wall goal is never reached whatever the plan, so a plan's expected reaching
cost for it is ``(1 - p) · cost_open + p · const``, with the door-open world's argmin (a goal on
the start's side: the best plan never uses the door).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import nn

from torchrl_jepa.tasks.oracles import check_discount, discounted_cost
from torchrl_jepa.tasks.wall import sim as wall

STATE_DIM = 8  # (x, y, wall_x, door_y, c2g_0..3)


def _norm(x: torch.Tensor) -> torch.Tensor:
    return torch.linalg.vector_norm(x, dim=-1)


def segment_clear(p: torch.Tensor, q: torch.Tensor, layouts: torch.Tensor) -> torch.Tensor:
    """bool [...]: the segment ``p -> q`` misses both wall pieces (faces may be grazed).

    Args:
        p, q: float [..., 2]; layouts: float or long [..., 2]; broadcast together.
    """
    eps = 1e-4
    layouts = layouts.to(p.dtype)
    wx, dy = layouts[..., 0], layouts[..., 1]
    half_w, half_d = wall.WALL_THICKNESS / 2, wall.DOOR_HEIGHT / 2
    lo = torch.maximum(torch.minimum(p[..., 0], q[..., 0]), wx - half_w + eps)
    hi = torch.minimum(torch.maximum(p[..., 0], q[..., 0]), wx + half_w - eps)
    dx, dy_seg = q[..., 0] - p[..., 0], q[..., 1] - p[..., 1]
    vertical = dx.abs() < 1e-9
    safe_dx = torch.where(vertical, torch.ones_like(dx), dx)
    y_lo = p[..., 1] + (lo - p[..., 0]) / safe_dx * dy_seg
    y_hi = p[..., 1] + (hi - p[..., 0]) / safe_dx * dy_seg
    y1 = torch.where(vertical, torch.minimum(p[..., 1], q[..., 1]), y_lo)
    y2 = torch.where(vertical, torch.maximum(p[..., 1], q[..., 1]), y_hi)
    in_door = (torch.minimum(y1, y2) > dy - half_d - eps) & (
        torch.maximum(y1, y2) < dy + half_d + eps
    )
    return (lo > hi) | in_door


@torch.no_grad()
def read_wall_state(pixels: torch.Tensor) -> torch.Tensor:
    """The oracle encoder: ``pixels uint8 [N, 2, 64, 64] -> float [N, 8]``.

    ``(x, y)`` is the blob's centroid (within ~0.1 px of the true position away from the border),
    ``(wall_x, door_y)`` is read from the wall channel, and ``c2g`` are the shortest-path lengths
    from the four door corners to ``(x, y)``.
    """
    blob, walls = pixels[:, 0].float(), pixels[:, 1]
    grid = torch.arange(wall.SIZE, dtype=torch.float32)
    mass = blob.sum((1, 2)).clamp_min(1e-6)
    x = (blob.sum(1) * grid).sum(1) / mass
    y = (blob.sum(2) * grid).sum(1) / mass
    inner = walls[:, 1:-1, 1:-1] > 0
    wall_x = inner.any(1).float().argmax(1) + 2  # the wall's first column (inner index + 1) + 1
    rows = torch.arange(len(pixels))
    door_y = (~inner[rows, :, wall_x - 1]).float().argmax(1) + 1 + wall.DOOR_HEIGHT // 2
    layouts = torch.stack([wall_x, door_y], -1)
    pos = torch.stack([x, y], -1)
    c2g = wall.geodesic_distance(wall.door_corners(layouts), pos[:, None], layouts[:, None])
    return torch.cat([pos, layouts.float(), c2g], -1)


class TrueWallDynamics(nn.Module):
    """The real Wall simulator on oracle latents ``[N, 8]`` (layout and c2g passed through).

    Deterministic and door open (the σ = 0 ladder; a noisy Wall's steps each particle with its
    own noise, :class:`~torchrl_jepa.tasks.wall.particles.NoisyWallDynamics`).
    """

    def __init__(self, max_norm: float):
        super().__init__()
        self.max_norm = float(max_norm)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        layouts = z[:, 2:4].round().long()
        q = wall.step_positions(z[:, :2], action.to(z.dtype), layouts, self.max_norm)
        return torch.cat([q, z[:, 2:]], -1)


class GeodesicCost(nn.Module):
    """True shortest-path length from ``z``'s position to the goal ``g``'s (oracle latents).

    Through the door, always: a door that may be closed (``task.door_closed``) changes no
    plan's ranking (the module's note).

    A shortest path is straight, or bends first at a door corner visible from the start and then
    follows the geodesic from that corner, which the goal latent carries (``g[..., 4:8]``).
    """

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        p, lay, goal, c2g = z[..., :2], z[..., 2:4], g[..., :2], g[..., 4:8]
        corners = wall.door_corners(lay.round().long()).to(p.dtype)  # [..., 4, 2]
        direct = torch.where(segment_clear(p, goal, lay), _norm(p - goal), torch.inf)
        seen = segment_clear(p[..., None, :], corners, lay[..., None, :])
        via = torch.where(seen, _norm(p[..., None, :] - corners) + c2g, torch.inf).amin(-1)
        return torch.minimum(direct, via)


class DiscountedValueCost(GeodesicCost):
    """``-V*(s, g) = (1 - γ^(d/ℓ)) / (1 - γ)``: the optimal discounted value of the reaching cost
    ``1[s ≠ g]`` when the goal is ``d/ℓ`` steps away (d the shortest path, ℓ px per step). It
    saturates at ``1 / (1 - γ)`` far from the goal, as a learned value of discount γ does."""

    def __init__(self, gamma: float, step_length: float):
        super().__init__()
        self.gamma, self.step_length = check_discount(gamma, step_length)

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        return discounted_cost(super().forward(z, g), self.gamma, self.step_length)


class LearnedDistanceTable(nn.Module):
    """A learned distance on true states: ``d(E(render(s)), E(render(g)))``, bilinear in a table.

    For each layout the frames of a position grid (``grid_step`` px) are encoded once; for each
    goal the distances from every grid point to it form a table, interpolated at ``z``'s position.
    The goal side is exact (the goal frame itself); :meth:`interpolation_error` measures the state
    side against exact encodings.

    Args:
        encode: ``pixels uint8 [N, 2, 64, 64] -> z [N, D]``.
        distance: the learned planning distance ``(z_s [..., D], z_g [..., D]) -> [...]``.
        grid_step: spacing of the position grid (px).
    """

    def __init__(self, encode: Callable, distance: Callable, grid_step: float = 1.0):
        super().__init__()
        self.encode, self.distance, self.grid_step = encode, distance, float(grid_step)
        self.coords = torch.arange(wall.FREE_LO, wall.FREE_HI + 1e-6, self.grid_step)
        self._grid_latents: dict[tuple[int, int], torch.Tensor] = {}
        self._tables: dict[tuple, torch.Tensor] = {}

    def _latents(self, layout: tuple[int, int]) -> torch.Tensor:
        if layout not in self._grid_latents:
            xx, yy = torch.meshgrid(self.coords, self.coords, indexing="ij")
            grid = torch.stack([xx.reshape(-1), yy.reshape(-1)], -1)
            lay = torch.tensor([layout]).expand(len(grid), 2)
            z = [
                self.encode(wall.render(grid[i : i + 2048], lay[i : i + 2048])).float()
                for i in range(0, len(grid), 2048)
            ]
            self._grid_latents[layout] = torch.cat(z)
        return self._grid_latents[layout]

    def table(self, goal: torch.Tensor, layout: tuple[int, int]) -> torch.Tensor:
        """float [G, G]: the learned distance from each grid point ``(x_i, y_j)`` to ``goal``."""
        key = (*layout, *goal.tolist())
        if key not in self._tables:
            zg = self.encode(wall.render(goal.reshape(1, 2), torch.tensor([layout]))).float()
            z = self._latents(layout)
            d = torch.cat([self.distance(z[i : i + 4096], zg) for i in range(0, len(z), 4096)])
            self._tables[key] = d.float().reshape(len(self.coords), len(self.coords))
        return self._tables[key]

    def lookup(self, positions: torch.Tensor, table: torch.Tensor) -> torch.Tensor:
        """Bilinear interpolation of ``table [G, G]`` at ``positions float [..., 2]``."""
        n = len(self.coords)
        u = ((positions - self.coords[0]) / self.grid_step).clamp(0, n - 1 - 1e-6)
        i0 = u.floor().long()
        f = u - i0
        x0, y0 = i0[..., 0], i0[..., 1]
        x1, y1 = (x0 + 1).clamp_max(n - 1), (y0 + 1).clamp_max(n - 1)
        fx, fy = f[..., 0], f[..., 1]
        top = table[x0, y0] * (1 - fx) + table[x1, y0] * fx
        bottom = table[x0, y1] * (1 - fx) + table[x1, y1] * fx
        return top * (1 - fy) + bottom * fy

    @torch.no_grad()
    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        z, g = torch.broadcast_tensors(z, g)
        shape = z.shape[:-1]
        z, g = z.reshape(-1, z.shape[-1]), g.reshape(-1, g.shape[-1])
        goals, inverse = torch.unique(g[:, :4], dim=0, return_inverse=True)
        out = torch.empty(len(z))
        for k, goal in enumerate(goals):
            rows = inverse == k
            layout = (int(goal[2].round()), int(goal[3].round()))
            out[rows] = self.lookup(z[rows, :2], self.table(goal[:2], layout))
        return out.reshape(shape)

    @torch.no_grad()
    def interpolation_error(
        self, goal: torch.Tensor, layout: tuple[int, int], num: int = 500, seed: int = 0
    ) -> dict[str, float]:
        """Mean and max ``|table - exact|`` at ``num`` random free positions, and the mean exact
        distance (the scale to read them against)."""
        gen = torch.Generator().manual_seed(seed)
        lay = torch.tensor([layout]).expand(num, 2)
        p = wall.sample_free_positions(lay, gen)
        zg = self.encode(wall.render(goal.reshape(1, 2), lay[:1])).float()
        exact = self.distance(self.encode(wall.render(p, lay)).float(), zg).float()
        approx = self.lookup(p, self.table(goal, layout))
        err = (approx - exact).abs()
        return {
            "mean_abs_error": float(err.mean()),
            "max_abs_error": float(err.max()),
            "mean_distance": float(exact.mean()),
            "positions": num,
        }
