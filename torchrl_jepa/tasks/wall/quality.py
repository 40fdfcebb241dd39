"""Value quality of the Wall: the learned planning distance −V(s, g) against the truth, on random
held-out (state, goal) pairs.

The reference is the door-open, noiseless geodesic (:data:`VALUE_REFERENCE`). Where the door may
be closed (``task.door_closed`` p > 0) a second one is the expected discounted value of the
reaching cost (:func:`expected_reaching_cost`), and :func:`cross_ratio` says how much more a
distance charges a goal across the wall than one on the start's side at the same geodesic.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from torchrl_jepa.metrics import pearson, spearman
from torchrl_jepa.tasks.oracles import check_discount, discounted_cost
from torchrl_jepa.tasks.wall import sim as wall

VALUE_REFERENCE = "geodesic, door open, no noise"  # what wall_value_quality compares -V with
CROSS_RATIO_BIN = 5.0  # px: the geodesic bins of cross_ratio
CROSS_RATIO_MIN_PAIRS = 10  # pairs of each kind a bin needs


def expected_reaching_cost(
    geodesic: torch.Tensor, cross: torch.Tensor, door_closed: float, gamma: float, step: float
) -> torch.Tensor:
    """float [N]: ``E[-V(s, g)]``, the expected discounted reaching cost when the door is closed
    with probability ``door_closed`` p, unseen.

    ``-V_open = (1 - γ^(d/ℓ)) / (1 - γ)`` (d the door-open ``geodesic``, ℓ = ``step`` px per
    step); behind a closed door a goal across the wall (``cross``) is never reached,
    ``-V_closed = 1 / (1 - γ)``, one on the start's side costs ``-V_open``: the expectation is
    ``(1 - p) · (-V_open) + p · (-V_closed)``.

    Args:
        geodesic: float [N] (px); cross: bool [N], start and goal on opposite sides.
    """
    if not 0 <= door_closed <= 1:
        raise ValueError(f"door_closed must lie in [0, 1], got {door_closed}")
    gamma, step = check_discount(gamma, step)
    v_open = discounted_cost(geodesic, gamma, step)
    return torch.where(cross, (1 - door_closed) * v_open + door_closed / (1 - gamma), v_open)


def cross_ratio(
    values: torch.Tensor,
    geodesic: torch.Tensor,
    cross: torch.Tensor,
    bin_width: float = CROSS_RATIO_BIN,
    min_pairs: int = CROSS_RATIO_MIN_PAIRS,
) -> float | None:
    """How much more ``values`` charge a cross-wall goal than a same-side one at the same geodesic.

    Pairs are binned by their geodesic (``bin_width`` px); in each bin with ``min_pairs`` of both
    kinds (and a positive same-side mean), the mean over cross-wall pairs over the mean over
    same-side ones; returned: the mean of these ratios (None: no such bin). A distance of the
    door-open world (a function of the geodesic) gives about 1, the optimistic value; a closed
    door's chance makes the expected cost's larger (:func:`expected_reaching_cost`).

    Args:
        values: float [N]; geodesic: float [N] (px); cross: bool [N].
    """
    bins = (geodesic / bin_width).floor().long()
    ratios = []
    for b in torch.unique(bins):
        inside = bins == b
        across, same = values[inside & cross], values[inside & ~cross]
        if min(len(across), len(same)) >= min_pairs and same.mean() > 0:
            ratios.append(float(across.double().mean() / same.double().mean()))
    return sum(ratios) / len(ratios) if ratios else None


@torch.no_grad()
def wall_value_quality(
    encode: Callable[[torch.Tensor], torch.Tensor],
    distance: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    num_pairs: int = 2000,
    seed: int = 12345,
    batch_size: int = 500,
    layouts: torch.Tensor | None = None,
    *,
    door_closed: float = 0.0,
    gamma: float | None = None,
    step_length: float | None = None,
) -> dict[str, float | int | str | None]:
    """Correlation between the planning distance d(E(s), E(g)) = −V(s, g) and the truth, on
    random held-out (state, goal) pairs.

    The reference is the geodesic of the deterministic, door-open world (``reference``), whatever
    the task's ``noise`` and ``door_closed``. On a noisy Wall it stays the noiseless geodesic (the
    noise has mean zero; the expected hitting time has no closed form). Where the door may be
    closed (``door_closed`` p > 0) the geodesic is the optimistic reference (the best case, the
    one an expectile τ → 1 value estimates), and the ``*_expected`` keys compare with the
    expected discounted reaching cost at the run's γ (:func:`expected_reaching_cost`).

    Args:
        encode: ``pixels uint8 [N, 2, 64, 64] -> z [N, D]``.
        distance: ``(z_s [N, D], z_g [N, D]) -> d [N]``.
        num_pairs: number of pairs; half of them are forced onto opposite sides of the wall.
        seed: seed of the pairs (keep it apart from the training data seed).
        layouts: ``long [P, 2]``, the layouts the pairs are drawn on (the task's evaluation
            layouts, :func:`~torchrl_jepa.tasks.wall.sim.layout_pool`); None: all layouts.
        door_closed: the task's probability p of a closed door (0: no expected keys).
        gamma, step_length: the discount of the run's value and the mean step length ℓ (px) of
            the expected cost; needed where ``door_closed`` > 0.

    Returns:
        ``spearman``, ``pearson`` over all pairs and ``spearman_cross``, ``pearson_cross`` over
        the pairs on opposite sides of the wall, plus ``num_pairs`` and ``reference``. Where
        ``door_closed`` > 0 also ``spearman_expected``, ``pearson_expected`` (all pairs, against
        the expected cost; within the cross-wall pairs its order is the geodesic's, so
        ``spearman_cross`` serves both), ``cross_ratio`` (:func:`cross_ratio` of d: about 1
        for an optimistic value) with ``cross_ratio_expected`` (the same of the expected cost:
        what a value of the expected cost gives), and ``reference_expected``.
    """
    if not 0 <= door_closed <= 1:
        raise ValueError(f"door_closed must lie in [0, 1], got {door_closed}")
    if door_closed > 0 and (gamma is None or step_length is None):
        raise ValueError(
            f"door_closed {door_closed} > 0: the expected value needs gamma and step_length,"
            f" got gamma={gamma}, step_length={step_length}"
        )
    g = torch.Generator().manual_seed(seed)
    layouts = wall.sample_layouts(num_pairs, g, layouts)
    s = wall.sample_free_positions(layouts, g)
    goal = wall.sample_free_positions(layouts, g)
    half = num_pairs // 2  # the second half: start/goal in opposite rooms
    s[half:], goal[half:] = wall.sample_start_goal(layouts[half:], g, margin=0.5)
    true = wall.geodesic_distance(s, goal, layouts)
    learned = []
    for i in range(0, num_pairs, batch_size):
        sl = slice(i, i + batch_size)
        zs = encode(wall.render(s[sl], layouts[sl]))
        zg = encode(wall.render(goal[sl], layouts[sl]))
        learned.append(distance(zs, zg).float().cpu())
    learned = torch.cat(learned)
    cross = wall.side_of_wall(s, layouts) != wall.side_of_wall(goal, layouts)
    out: dict[str, float | int | str | None] = {
        "spearman": spearman(learned, true),
        "pearson": pearson(learned, true),
        "spearman_cross": spearman(learned[cross], true[cross]),
        "pearson_cross": pearson(learned[cross], true[cross]),
        "num_pairs": num_pairs,
        "reference": VALUE_REFERENCE,
    }
    if door_closed > 0:
        expected = expected_reaching_cost(true, cross, door_closed, gamma, step_length)
        out |= {
            "spearman_expected": spearman(learned, expected),
            "pearson_expected": pearson(learned, expected),
            "cross_ratio": cross_ratio(learned, true, cross),
            "cross_ratio_expected": cross_ratio(expected, true, cross),
            "reference_expected": (
                f"expected discounted reaching cost, gamma {gamma}, step {step_length} px: door"
                f" closed with p {door_closed} (a cross-wall goal never reached, 1/(1-gamma)),"
                " else (1 - gamma^(d/step))/(1 - gamma) of the door-open geodesic d"
            ),
        }
    return out
