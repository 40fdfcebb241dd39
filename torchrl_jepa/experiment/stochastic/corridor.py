"""What the door variant can show at all: the exact τ-expectile value of a random walk on a
corridor with a hidden door (:func:`corridor_cross_ratios`)."""

from __future__ import annotations


def corridor_cross_ratios(
    tau: float, p: float, gamma: float = 0.98, cells: int = 21
) -> tuple[float, float]:
    """What the door variant can show, on a corridor: ``(expectile's, hidden door's)``.

    A random walk (±1, staying at the ends) on ``cells`` cells with a door after the middle cell,
    closed w.p. ``p`` for a whole episode and unseen. A value over positions sees the door pass
    w.p. 1 - p at *every* attempt; its exact τ-expectile value (cost 1[s ≠ g], V(g, g) = 0 as a
    distance's) is iterated to its fixed point. Returns the cost of a goal ``d = cells // 2``
    cells away across the door over that of one on the same side, for that value and for the
    hidden door's expected cost (never reached when closed: 1 / (1 - γ))."""
    import numpy as np

    half = cells // 2  # the door is between cells half and half + 1
    kernel = np.zeros((cells, cells))
    for s in range(cells):
        for move in (-1, 1):
            t = min(max(s + move, 0), cells - 1)
            if {s, t} == {half, half + 1}:
                kernel[s, t] += 0.5 * (1 - p)
                kernel[s, s] += 0.5 * p
            else:
                kernel[s, t] += 0.5
    cost = 1.0 - np.eye(cells)  # [s, g]
    value = np.zeros((cells, cells))  # V[s, g]
    for _ in range(100_000):  # contraction γ; one weighted-mean step of the expectile per sweep
        target = -cost[:, None, :] + gamma * value[None, :, :]  # [s, s', g]
        weight = kernel[:, :, None] * np.where(target > value[:, None, :], tau, 1 - tau)
        new = (weight * target).sum(1) / weight.sum(1)
        np.fill_diagonal(new, 0.0)
        done = np.abs(new - value).max() < 1e-10
        value = new
        if done:
            break
    d, start = half, half - half // 2
    same, cross = -value[0, d], -value[start, start + d]
    reach = (1 - gamma**d) / (1 - gamma)
    return float(cross / same), float((p / (1 - gamma) + (1 - p) * reach) / reach)
