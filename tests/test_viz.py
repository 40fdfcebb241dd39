"""The plots are written as valid PNG files."""

import torch

from torchrl_jepa.experiment.plots import plot_training_curves
from torchrl_jepa.tasks.wall.plots import plot_value_landscape, plot_wall_trajectories

PNG = b"\x89PNG\r\n\x1a\n"


def test_plots_are_written(tmp_path):
    positions = torch.cumsum(torch.randn(5, 20, 2), 1) + 30
    layouts = torch.tensor([[30, 20]] * 5)
    paths = [
        plot_wall_trajectories(
            positions,
            layouts,
            torch.full((5, 2), 40.0),
            torch.tensor([1, 0, 1, 0, 1]).bool(),
            tmp_path / "traj.png",
        ),
        plot_value_landscape(
            lambda px: px[:, 0].flatten(1).float()[:, :8],
            lambda a, b: (a - b).norm(dim=-1),
            (30, 20),
            torch.tensor([[50.0, 50.0]]),
            tmp_path / "value.png",
            step=4.0,
        ),
        plot_training_curves(
            [{"step": i, "loss": 1.0 / (i + 1), "loss_pred": 0.5, "lr": 1e-3} for i in range(5)],
            tmp_path / "curves.png",
        ),
    ]
    for p in paths:
        assert open(p, "rb").read(8) == PNG
    assert sorted(f.name for f in tmp_path.iterdir()) == ["curves.png", "traj.png", "value.png"]
