"""Oracle world models of the Wall task for planner tests: true positions as latents."""

import torch
from torch import nn

from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.oracles import segment_clear as visible  # the library's own test

WB = wall.PRESETS["wb"].max_norm


def _norm(x: torch.Tensor) -> torch.Tensor:
    return torch.linalg.vector_norm(x, dim=-1)


class FreeDynamics(nn.Module):
    """Obstacle-free true dynamics on positions: ``z + clip_norm(a)``."""

    def __init__(self, max_norm: float = WB):
        super().__init__()
        self.max_norm = max_norm

    def forward(self, z, a):
        return z + wall.clip_action_norm(a, self.max_norm)


class WallDynamics(nn.Module):
    """True Wall dynamics on latents ``(x, y, wall_x, door_y, c2g_0..3)``.

    A move that would cross a wall piece is cancelled (the data generator's rule; the simulator
    stops at the contact point instead), then the position is kept inside the border. The layout
    and goal dims are passed through.
    """

    def forward(self, z, a):
        p, lay = z[:, :2], z[:, 2:4]
        q = p + wall.clip_action_norm(a, WB)
        q = torch.where(visible(p, q, lay)[:, None], q, p)
        q = q.clamp(wall.FREE_LO + 1e-3, wall.FREE_HI - 1e-3)
        return torch.cat([q, z[:, 2:]], -1)


class GeodesicDistance(nn.Module):
    """True shortest-path length from ``z``'s position to ``g``'s around the wall.

    A shortest path is straight, or bends first at a door corner visible from the start and then
    follows the geodesic from that corner, whose length to the goal (``g[..., 4:8]``) is
    precomputed with :func:`wall.geodesic_distance`.
    """

    def forward(self, z, g):
        p, lay, c2g, gp = z[..., :2], z[..., 2:4], g[..., 4:8], g[..., :2]
        c = wall.door_corners(lay.round().long())  # [..., 4, 2]
        direct = torch.where(visible(p, gp, lay), _norm(p - gp), torch.inf)
        vis = visible(p[..., None, :], c, lay[..., None, :])
        via = torch.where(vis, _norm(p[..., None, :] - c) + c2g, torch.inf).amin(-1)
        return torch.minimum(direct, via)


class PositionDistance(nn.Module):
    """Plain Euclidean distance between the positions (first two latent dims)."""

    def forward(self, z, g):
        return _norm(z[..., :2] - g[..., :2])


def wall_latents(pos, goal, layouts):
    """Oracle "encoder": ``(x, y, wall_x, door_y, corner-to-goal geodesics)`` for state and goal."""
    c2g = wall.geodesic_distance(wall.door_corners(layouts), goal[:, None], layouts[:, None])
    extra = torch.cat([layouts.float(), c2g], -1)
    return torch.cat([pos, extra], -1), torch.cat([goal, extra], -1)
