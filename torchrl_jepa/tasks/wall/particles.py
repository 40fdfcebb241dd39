"""Expected-cost oracles of a noisy Wall (``task.noise`` σ > 0): M noise particles per latent.

On a noisy Wall the executed step is ``clip(a) + ε``, ``ε ~ N(0, σ² I)``, and the deterministic
oracles (:mod:`~torchrl_jepa.tasks.wall.oracles`) plan the mean path. These make the cost MPPI
minimises the *expected* cost of an open-loop plan over the step noise, on M particles:

* the oracle latent ``float [N, 2M + 8]`` is ``(x_1, y_1, ..., x_M, y_M, wall_x, door_y,
  c2g_0..3, key, t)``: M particle positions, the layout and the goal's corner geodesics (as in
  :func:`~torchrl_jepa.tasks.wall.oracles.read_wall_state`), the noise key, the steps taken;
* :class:`ParticleWallState` reads a frame, replicates its position M times (a goal's particles
  are identical), keys the noise by a hash of the frame and sets ``t = 0``;
* :class:`NoisyWallDynamics` steps every particle with the simulator
  (:func:`~torchrl_jepa.tasks.wall.sim.step_positions`: its collision rule, the door open) and
  its own noise ``σ · bank[key, t, m]``, a bank drawn once from a seeded generator;
* :class:`ParticleCost` averages a per-particle cost (geodesic, discounted value, learned
  table) over the particles, against the goal's position.

Common random numbers: particle m's noise at step t depends only on the start frame's key, so the
K candidate plans of one planning call (and MPPI's iterations) meet the same M noise paths and
their costs differ by their actions, not by the luck of their draws; the next replanning step's
frame gives another key, other paths. Everything is a function of the frame and the bank's seed:
the ladder's rows are reproducible and independent of which rows run before them.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn

from torchrl_jepa.tasks.oracles import Oracles
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.oracles import STATE_DIM, read_wall_state

#: M: particles per latent. The ladder imagines K x H x M simulator steps per problem and plan,
#: so M multiplies rows (a)-(c)'s cost (8.5x at M = 8, CPU); with common random numbers the
#: candidates' ranking needs no large M (a door-edge plan against a door-middle one, σ 0.5 px:
#: 97 % of the scenario sets rank them as the expectation does at M = 8, 99.4 % at 16), and
#: each replanning step draws new paths, so an episode averages over many more.
PARTICLES = 8
NOISE_KEYS = 512  # scenario sets in the bank (a frame's hash picks one)
NOISE_STEPS = 256  # steps per scenario (a longer horizon wraps around)
NOISE_SEED = 20_260_041  # the bank's and the frame hash's default seed
_LAYOUT = STATE_DIM - 2  # (wall_x, door_y, c2g_0..3) after the particles


def particle_state_dim(particles: int) -> int:
    """``2M + 8``: the size of an oracle latent of ``particles`` particles."""
    return 2 * _check_particles(particles) + _LAYOUT + 2


def _check_particles(particles: int) -> int:
    if isinstance(particles, bool) or not isinstance(particles, int) or particles < 1:
        raise ValueError(f"particles must be an integer >= 1, got {particles!r}")
    return particles


def _check_latent(z: torch.Tensor, particles: int, name: str = "z") -> None:
    dim = particle_state_dim(particles)
    if z.shape[-1:] != (dim,):
        raise ValueError(
            f"{name} must have shape [..., {dim}] ({particles} particles: 2M + 8), got"
            f" {list(z.shape)}"
        )


class ParticleWallState:
    """The oracle encoder of M particles: ``pixels uint8 [N, 2, 64, 64] -> float [N, 2M + 8]``.

    The position, layout and corner geodesics of :func:`~torchrl_jepa.tasks.wall.oracles.read_wall_state`,
    the position replicated M times, ``key`` a hash of the agent channel in ``[0, NOISE_KEYS)``
    and ``t = 0``.
    """

    def __init__(self, particles: int = PARTICLES, seed: int = NOISE_SEED):
        self.particles = _check_particles(particles)
        gen = torch.Generator().manual_seed(seed + 1)  # apart from the bank's draws
        self._weights = torch.randint(1, 2**20, (wall.SIZE * wall.SIZE,), generator=gen)

    @torch.no_grad()
    def __call__(self, pixels: torch.Tensor) -> torch.Tensor:
        z = read_wall_state(pixels)
        blob = pixels[:, 0].reshape(len(pixels), -1).long().cpu()
        key = (blob * self._weights).sum(1) % NOISE_KEYS
        pos = z[:, :2].repeat(1, self.particles)
        return torch.cat([pos, z[:, 2:], key[:, None].float(), torch.zeros(len(z), 1)], -1)


class NoisyWallDynamics(nn.Module):
    """The real Wall simulator on M particles, each with its own Gaussian step noise.

    ``z float [..., 2M + 8], action float [..., 2] -> z_next``: particle m moves by
    ``clip(action) + σ · bank[key, t, m]`` under the simulator's collision rule (door open), ``t``
    counts the steps; layout, geodesics and key pass through. ``bank float [NOISE_KEYS,
    NOISE_STEPS, M, 2]`` is standard normal, drawn once from ``seed``. At ``noise = 0`` no noise
    is added: every particle takes :class:`~torchrl_jepa.tasks.wall.oracles.TrueWallDynamics`'s
    step, bit for bit.

    Args:
        max_norm: the action bound (px). noise: σ (px), >= 0. particles: M. seed: the bank's.
    """

    def __init__(
        self, max_norm: float, noise: float, particles: int = PARTICLES, seed: int = NOISE_SEED
    ):
        super().__init__()
        if not noise >= 0:
            raise ValueError(f"noise must be >= 0, got {noise}")
        self.max_norm, self.noise = float(max_norm), float(noise)
        self.particles = _check_particles(particles)
        gen = torch.Generator().manual_seed(seed)
        bank = torch.randn(NOISE_KEYS, NOISE_STEPS, self.particles, 2, generator=gen)
        self.register_buffer("bank", bank, persistent=False)

    def forward(self, z: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        m = self.particles
        _check_latent(z, m)
        shape = z.shape
        z = z.reshape(-1, shape[-1])
        n = len(z)
        actions = action.reshape(n, 2).to(z.dtype).repeat_interleave(m, 0)
        layouts = z[:, 2 * m : 2 * m + 2].round().long().repeat_interleave(m, 0)
        noise = None
        if self.noise > 0:
            key, t = z[:, -2].long(), z[:, -1].long() % NOISE_STEPS
            noise = self.noise * self.bank.to(z.device)[key, t].reshape(n * m, 2)
        pos = z[:, : 2 * m].reshape(n * m, 2)
        q = wall.step_positions(pos, actions, layouts, self.max_norm, noise)
        out = torch.cat([q.reshape(n, 2 * m), z[:, 2 * m : -1], z[:, -1:] + 1], -1)
        return out.reshape(shape)


class ParticleCost(nn.Module):
    """The mean over M particles of a per-particle cost of oracle latents ``[..., 8]``.

    ``z, g float [..., 2M + 8] -> float [...]``: ``cost`` of each particle of ``z`` against the
    goal's first particle (a goal's are identical, :class:`ParticleWallState`), averaged: the
    Monte-Carlo expected cost. With M = 1 it is ``cost`` itself, bit for bit.

    Args:
        cost: a cost of ``[..., 8]`` latents (:class:`~torchrl_jepa.tasks.wall.oracles.GeodesicCost`,
            :class:`~torchrl_jepa.tasks.wall.oracles.DiscountedValueCost`,
            :class:`~torchrl_jepa.tasks.wall.oracles.LearnedDistanceTable`).
        particles: M.
    """

    def __init__(self, cost: nn.Module, particles: int = PARTICLES):
        super().__init__()
        self.cost, self.particles = cost, _check_particles(particles)

    @property
    def grid_step(self) -> float:
        """The wrapped table's spacing (row (c))."""
        return self.cost.grid_step

    def forward(self, z: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
        m = self.particles
        _check_latent(z, m)
        _check_latent(g, m, "g")
        rest = slice(2 * m, 2 * m + _LAYOUT)
        pos = z[..., : 2 * m].unflatten(-1, (m, 2))
        zp = torch.cat([pos, z[..., None, rest].expand(*pos.shape[:-1], _LAYOUT)], -1)
        gp = torch.cat([g[..., :2], g[..., rest]], -1)[..., None, :]
        return self.cost(zp, gp).mean(-1)


def expected_cost_oracles(
    oracles: Oracles,
    max_norm: float,
    noise: float,
    particles: int = PARTICLES,
    seed: int = NOISE_SEED,
) -> Oracles:
    """The deterministic Wall's ``oracles`` on M particles of step noise σ = ``noise``: the
    particle encoder and dynamics, and each cost averaged over the particles (the table's error
    is the wrapped table's)."""
    return dataclasses.replace(
        oracles,
        read_state=ParticleWallState(particles, seed),
        dynamics=NoisyWallDynamics(max_norm, noise, particles, seed),
        state_dim=particle_state_dim(particles),
        geodesic=ParticleCost(oracles.geodesic, particles),
        discounted=ParticleCost(oracles.discounted, particles),
        table=ParticleCost(oracles.table, particles),
    )
