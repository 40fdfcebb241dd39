"""Success-rate intervals and the value-quality metric."""

import pytest
import scipy.stats
import torch

from torchrl_jepa.metrics import pearson, spearman, wilson_interval
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall import wall_value_quality


def test_wilson_interval_known_values():
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson_interval(0, 20)[0] == 0.0 and wilson_interval(20, 20)[1] == 1.0
    assert wilson_interval(6, 6)[1] == 1.0, "exact, not 1 - 1e-16 (a negative plot error bar)"


def test_correlations_match_scipy_including_ties():
    g = torch.Generator().manual_seed(0)
    x = torch.randn(300, generator=g)
    y = x + 0.5 * torch.randn(300, generator=g)
    x[:20] = 0.0  # ties
    assert spearman(x, y) == pytest.approx(scipy.stats.spearmanr(x, y).statistic, abs=1e-9)
    assert pearson(x, y) == pytest.approx(scipy.stats.pearsonr(x, y).statistic, abs=1e-9)


def _oracle_encode(pixels):
    """Reads (x, y, wall_x, door_y) back from the two image channels."""
    blob, walls = pixels[:, 0].double(), pixels[:, 1]
    grid = torch.arange(64, dtype=torch.double)
    mass = blob.sum((1, 2))
    x = (blob.sum(1) * grid).sum(1) / mass
    y = (blob.sum(2) * grid).sum(1) / mass
    inner = walls[:, 1:-1, 1:-1] > 0
    wall_x = inner.any(1).float().argmax(1) + 1 + 1  # first wall column + 1 = centre
    door_y = (~inner[torch.arange(len(pixels)), :, wall_x - 1]).float().argmax(1) + 1 + 4
    return torch.stack([x, y, wall_x.double(), door_y.double()], -1)


def test_value_quality_of_oracles():
    geo = lambda zs, zg: wall.geodesic_distance(zs[:, :2], zg[:, :2], zs[:, 2:].round().long())  # noqa: E731
    euclid = lambda zs, zg: torch.linalg.vector_norm(zs[:, :2] - zg[:, :2], dim=-1)  # noqa: E731
    exact = wall_value_quality(_oracle_encode, geo, num_pairs=400, seed=1)
    naive = wall_value_quality(_oracle_encode, euclid, num_pairs=400, seed=1)
    assert exact["spearman"] > 0.999 and exact["spearman_cross"] > 0.999
    assert (
        naive["spearman_cross"] < exact["spearman_cross"] - 0.2
    )  # straight lines ignore the wall (0.64)
    assert exact["num_pairs"] == 400


def test_linear_probe_r2_finds_linear_content_and_only_that():
    from torchrl_jepa.metrics import linear_probe_r2

    g = torch.Generator().manual_seed(0)
    targets = torch.randn(3000, 2, generator=g)
    noise = torch.randn(3000, 64, generator=g)
    carried = torch.cat([targets @ torch.randn(2, 32, generator=g), noise], dim=1)
    assert min(linear_probe_r2(carried, targets)) > 0.99
    assert max(linear_probe_r2(noise, targets)) < 0.05
    # a nonlinear code of the target is not linearly decodable
    assert max(linear_probe_r2(torch.cos(3 * targets).repeat(1, 8), targets)) < 0.2
    with pytest.raises(ValueError, match="targets must have shape"):
        linear_probe_r2(noise, targets[:10])
    with pytest.raises(ValueError, match="train_fraction"):
        linear_probe_r2(noise, targets, train_fraction=1.0)


def test_pooled_successes_counts_each_run_s_episodes():
    from torchrl_jepa.metrics import pooled_successes

    runs = [{"success": 0.5, "episodes": 50}, {"success": 0.34, "episodes": 50}]
    assert pooled_successes(runs) == (42, 100)
    assert pooled_successes([{"success_rate": 0.2, "episodes": 10}], rate="success_rate") == (2, 10)
    assert pooled_successes([]) == (0, 0)
