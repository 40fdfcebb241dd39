"""Offline trajectory generators (paper appendix "Datasets").

Wall: actions are heading random walks, ``theta_t = theta_{t-1} + VonMises(0, kappa = 5)``, with
norms drawn from the preset's Gaussian and clipped to ``[norm_min, max_norm]``. Every trajectory
has its own random layout and exactly half of them pass through the door:

* *crossing* trajectories are door-anchored (as PLDM does): a door point and a crossing step ``k``
  are drawn, the heading walk is grown forwards and backwards from a heading pointing through the
  wall, and the start is placed so that the obstacle-free path reaches the door point at step
  ``k``. They are simulated with the real dynamics and kept only if they end on the other side
  of the wall from where they started;
* *non-crossing* trajectories start uniformly in the free space and are kept only if they never
  change side.

Candidates are drawn in batches until both halves are full, so the 50/50 split is exact and
verified on the simulated positions rather than assumed.

A stochastic Wall (``noise``, ``door_closed``) simulates the candidates with step noise, and
closes the door of each chosen trajectory with probability ``door_closed`` afterwards: the split
is that of the open-door world, the closed-door trajectories are re-simulated behind a solid wall.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from torchrl_jepa.data.format import trajectory_fields
from torchrl_jepa.tasks.wall import sim as wall

VON_MISES_KAPPA = 5.0


def heading_walk_actions(
    rng: np.random.Generator,
    preset: wall.WallPreset,
    n: int,
    length: int,
    anchor_step: np.ndarray | None = None,
    anchor_heading: np.ndarray | None = None,
) -> np.ndarray:
    """Heading random-walk actions ``float32 [n, length, 2]``.

    Without an anchor the initial heading is uniform. With ``anchor_step[i] = k`` and
    ``anchor_heading[i] = h``, action ``k`` has heading ``h`` and the walk is grown from there in
    both directions; the heading increments are VonMises(0, kappa) either way.
    """
    increments = rng.vonmises(0.0, VON_MISES_KAPPA, size=(n, length - 1))
    if anchor_step is None:
        theta0 = rng.uniform(0.0, 2 * math.pi, size=(n, 1))
        heading = np.concatenate([theta0, theta0 + np.cumsum(increments, axis=1)], axis=1)
    else:
        cum = np.concatenate([np.zeros((n, 1)), np.cumsum(increments, axis=1)], axis=1)
        heading = anchor_heading[:, None] + cum - cum[np.arange(n), anchor_step][:, None]
    norm = np.clip(
        rng.normal(preset.norm_mean, preset.norm_std, size=(n, length)),
        preset.norm_min,
        preset.max_norm,
    )
    actions = np.stack([norm * np.cos(heading), norm * np.sin(heading)], axis=-1)
    return actions.astype(np.float32)


def simulate(
    start: torch.Tensor,
    actions: torch.Tensor,
    layouts: torch.Tensor,
    max_norm: float,
    noise: torch.Tensor | None = None,
    door_open: torch.Tensor | None = None,
) -> torch.Tensor:
    """Positions ``float [B, T+1, 2]`` of agents that start at ``start`` and apply ``actions [B, T, 2]``
    (plus the step noise ``noise [B, T, 2]``, behind doors open where ``door_open [B]``; None:
    none, all open)."""
    positions = [start]
    for t in range(actions.shape[1]):
        eps = None if noise is None else noise[:, t]
        step = wall.step_positions(positions[-1], actions[:, t], layouts, max_norm, eps, door_open)
        positions.append(step)
    return torch.stack(positions, dim=1)


def _crossing_candidates(
    rng: np.random.Generator, preset: wall.WallPreset, n: int, length: int, pool
):
    layouts = _layouts(rng, n, pool)
    door = np.stack(
        [
            layouts[:, 0] + rng.uniform(-wall._HALF_WALL, wall._HALF_WALL, n),
            layouts[:, 1] + rng.uniform(-(wall._HALF_DOOR - 1), wall._HALF_DOOR - 1, n),
        ],
        axis=-1,
    )
    k = rng.integers(1, length, size=n)  # the agent is at the door point at frame k
    direction = np.where(rng.random(n) < 0.5, 0.0, math.pi)  # through the wall, either way
    heading = direction + rng.uniform(-math.pi / 4, math.pi / 4, n)
    actions = heading_walk_actions(rng, preset, n, length, anchor_step=k, anchor_heading=heading)
    before = np.arange(length)[None, :] < k[:, None]
    start = door - (actions * before[..., None]).sum(axis=1)
    return layouts, start.astype(np.float32), actions


def _random_candidates(
    rng: np.random.Generator, preset: wall.WallPreset, n: int, length: int, pool
):
    layouts = _layouts(rng, n, pool)
    start = rng.uniform(wall.FREE_LO, wall.FREE_HI, size=(n, 2)).astype(np.float32)
    actions = heading_walk_actions(rng, preset, n, length)
    return layouts, start, actions


def _layouts(rng: np.random.Generator, n: int, pool: np.ndarray | None) -> np.ndarray:
    if pool is not None:
        return pool[rng.integers(0, len(pool), n)]
    return np.stack(
        [rng.integers(*wall.WALL_X_RANGE, n), rng.integers(*wall.DOOR_Y_RANGE, n)], axis=-1
    )


def generate_wall_trajectories(
    preset: str | wall.WallPreset,
    num_trajectories: int = 1000,
    seed: int = 0,
    length: int = 64,
    progress: bool = True,
    layouts: torch.Tensor | None = None,
    noise: float = 0.0,
    door_closed: float = 0.0,
) -> tuple[TensorDict, dict]:
    """Generate a WS/WB offline dataset.

    Args:
        preset: ``"ws"``, ``"wb"`` or a :class:`~torchrl_jepa.tasks.wall.sim.WallPreset`.
        num_trajectories: number of trajectories; ``num_trajectories // 2`` of them cross the wall
            and the others never change side.
        seed: seed of every random draw; the same arguments give byte-identical arrays.
        length: actions per trajectory (frames = ``length + 1``).
        progress: show a tqdm progress bar.
        layouts: ``long [P, 2]``, the layouts a trajectory's own layout is drawn from
            (:func:`~torchrl_jepa.tasks.wall.sim.layout_pool`); None: all layouts.
        noise: σ (px) of the Gaussian noise added to every executed step (0: none, and no
            draw: the arrays of the noiseless dataset).
        door_closed: probability that a trajectory's door is closed (a solid wall). The door is
            drawn after the trajectories are chosen, so they are those of the open-door world
            (its 50/50 crossing split), the closed-door ones re-simulated with the same actions
            and noise; a closed-door trajectory never changes side. 0: no draw.

    Returns:
        ``(data, stats)``: ``data`` is a flat TensorDict ``[num_trajectories * (length + 1)]`` with
        ``pixels`` uint8 [2, 64, 64], ``action`` float [2] (zeros on the last frame), ``position``
        float [2], ``layout`` long [2] ``(wall_x, door_y)``, ``episode``, ``step`` and
        ``("next", "done")`` / ``("next", "truncated")`` True on the last frame of each trajectory,
        and, where ``door_closed > 0``, ``door_open`` bool (the trajectory's door; not rendered).
        ``stats`` holds the realised counts and action statistics.
    """
    preset = wall.get_preset(preset)
    if num_trajectories < 2:
        raise ValueError(f"num_trajectories must be >= 2, got {num_trajectories}")
    if length < 1:
        raise ValueError(f"length must be >= 1, got {length}")
    if not noise >= 0:
        raise ValueError(f"noise must be >= 0, got {noise}")
    if not 0 <= door_closed <= 1:
        raise ValueError(f"door_closed must lie in [0, 1], got {door_closed}")
    pool = None if layouts is None else wall.check_layouts(layouts).reshape(-1, 2).numpy()
    rng = np.random.default_rng(seed)
    want = {True: num_trajectories // 2, False: num_trajectories - num_trajectories // 2}
    kept: dict[bool, list] = {True: [], False: []}
    count = {True: 0, False: 0}
    with tqdm(
        total=num_trajectories, desc=f"{preset.name} trajectories", disable=not progress
    ) as bar:
        while count[True] < want[True] or count[False] < want[False]:
            for crossing, make in ((True, _crossing_candidates), (False, _random_candidates)):
                missing = want[crossing] - count[crossing]
                if missing <= 0:
                    continue
                n = max(64, 3 * missing)
                layouts, start, actions = (
                    torch.from_numpy(x) for x in make(rng, preset, n, length, pool)
                )
                ok = wall.is_free(start, layouts)
                layouts, start, actions = layouts[ok], start[ok], actions[ok]
                eps = _step_noise(rng, noise, actions.shape)
                positions = simulate(start, actions, layouts, preset.max_norm, eps)
                side = wall.side_of_wall(positions, layouts[:, None])
                if crossing:
                    select = side[:, 0] != side[:, -1]
                else:
                    select = (side == side[:, :1]).all(dim=1)
                idx = select.nonzero().squeeze(-1)[:missing]
                eps = actions.new_zeros(0, 1, 2) if eps is None else eps[idx]
                kept[crossing].append((layouts[idx], actions[idx], positions[idx], eps))
                count[crossing] += len(idx)
                bar.update(len(idx))

    layouts, actions, positions, eps = (
        torch.cat([p[i] for c in (True, False) for p in kept[c]]) for i in range(4)
    )
    # interleave crossing and non-crossing trajectories in a seeded random order
    order = torch.from_numpy(rng.permutation(num_trajectories))
    layouts, actions, positions = layouts[order], actions[order], positions[order]
    eps = eps[order] if noise > 0 else None

    side = wall.side_of_wall(positions, layouts[:, None])
    crosses = side[:, 0] != side[:, -1]
    never_changes = (side == side[:, :1]).all(dim=1)
    if int(crosses.sum()) != want[True] or int((~crosses & never_changes).sum()) != want[False]:
        raise RuntimeError("internal error: the realised crossing split is not the requested one")

    door_open = None
    if door_closed > 0:  # the behind-the-door outcome, independent of the trajectory chosen
        door_open = torch.from_numpy(rng.random(num_trajectories) >= door_closed)
        shut = ~door_open
        positions[shut] = simulate(
            positions[shut, 0],
            actions[shut],
            layouts[shut],
            preset.max_norm,
            None if eps is None else eps[shut],
            door_open[shut],
        )
        side = wall.side_of_wall(positions, layouts[:, None])
        crosses = side[:, 0] != side[:, -1]

    frames = length + 1
    data = _to_flat_tensordict(layouts, actions, positions)
    if door_open is not None:
        data["door_open"] = door_open[:, None].expand(-1, frames).reshape(-1).clone()
    norms = torch.linalg.vector_norm(actions, dim=-1)
    stats = {
        "num_trajectories": num_trajectories,
        "frames_per_trajectory": frames,
        "num_frames": num_trajectories * frames,
        "crossing_count": int(crosses.sum()),
        "crossing_fraction": float(crosses.float().mean()),
        "action_norm_mean": float(norms.mean()),
        "action_norm_std": float(norms.std()),
    }
    if door_open is not None:
        stats["door_closed_count"] = int((~door_open).sum())
    return data, stats


def candidate_rollouts(
    preset: str | wall.WallPreset,
    layouts: torch.Tensor,
    start: torch.Tensor,
    candidates: int,
    horizon: int,
    seed: int,
    noise: float = 0.0,
    action_std: float | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``candidates`` action sequences of ``horizon`` steps from each start, on the true dynamics
    (with step noise ``noise`` σ px; the door open).

    Args:
        layouts: long ``[n, 2]``, each start's layout.
        start: float ``[n, 2]`` free positions.
        action_std: None: heading random walks (the data's actions); a std (px): independent
            Gaussian actions of that std per coordinate, their norms clipped to the bound (an
            MPPI sampler's candidates around a zero mean).

    Returns:
        ``(positions float [n, K, T + 1, 2], actions float [n, K, T, 2], kinds long [n, K, T])``,
        the same for the same arguments; ``kinds`` says what each step did
        (:func:`~torchrl_jepa.tasks.wall.sim.step_kinds`).
    """
    preset = wall.get_preset(preset)
    if candidates < 1 or horizon < 1:
        raise ValueError(
            f"candidates and horizon must be >= 1, got candidates={candidates}, horizon={horizon}"
        )
    n, k = len(start), candidates
    rng = np.random.default_rng(seed)
    if action_std is None:
        actions = torch.from_numpy(heading_walk_actions(rng, preset, n * k, horizon))
    elif action_std > 0:
        gaussian = rng.normal(0.0, action_std, size=(n * k, horizon, 2)).astype(np.float32)
        actions = wall.clip_action_norm(torch.from_numpy(gaussian), preset.max_norm)
    else:
        raise ValueError(f"action_std must be > 0 (or None: the data's walks), got {action_std}")
    eps = _step_noise(rng, noise, actions.shape)
    layouts = layouts.repeat_interleave(k, 0)
    positions = simulate(start.repeat_interleave(k, 0), actions, layouts, preset.max_norm, eps)
    intended = wall.clip_action_norm(actions, preset.max_norm)
    if eps is not None:
        intended = intended + eps
    kinds = wall.step_kinds(
        positions[:, :-1], positions[:, 1:], intended, layouts[:, None].expand(-1, horizon, 2)
    )
    return (
        positions.reshape(n, k, horizon + 1, 2),
        actions.reshape(n, k, horizon, 2),
        kinds.reshape(n, k, horizon),
    )


def _step_noise(rng: np.random.Generator, sigma: float, shape: torch.Size) -> torch.Tensor | None:
    """Gaussian step noise ``float32 [*shape]`` of std ``sigma`` (None, and no draw, for 0)."""
    if sigma == 0:
        return None
    return torch.from_numpy(rng.normal(0.0, sigma, size=tuple(shape)).astype(np.float32))


def _to_flat_tensordict(
    layouts: torch.Tensor, actions: torch.Tensor, positions: torch.Tensor
) -> TensorDict:
    n, frames = positions.shape[:2]
    pad = torch.zeros(n, 1, actions.shape[-1], dtype=actions.dtype)
    flat_layouts = layouts[:, None].expand(n, frames, 2).reshape(-1, 2).contiguous()
    flat_positions = positions.reshape(-1, 2).contiguous()
    return TensorDict(
        {
            "pixels": wall.render(flat_positions, flat_layouts),
            "action": torch.cat([actions, pad], dim=1).reshape(-1, actions.shape[-1]),
            "position": flat_positions,
            "layout": flat_layouts,
            **trajectory_fields(n, frames),
        },
        batch_size=[n * frames],
    )
