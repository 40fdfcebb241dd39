"""Example 2: the JEPA losses on your own encoder and predictor.

Your encoder is any ``nn.Module`` (or function) of the observations, your predictor any one-step
module ``(z, a) -> z_next``; ``JEPAPredictionLoss`` rolls it out open-loop over each window and
``VCRegLoss`` keeps the latents from collapsing (pred_VCReg of the paper). The data: random walks
of the grid world of ``value_distance_grid.py`` from a TorchRL ``Collector``, one-hot actions::

    python examples/jepa_losses_own_modules.py [--steps 600]
"""

from __future__ import annotations

import argparse

import torch
from torch import nn

from torchrl_jepa import JEPAPredictionLoss, VCRegLoss

try:  # as a script (examples/ on sys.path) or imported by the tests
    from value_distance_grid import collect
except ImportError:  # pragma: no cover
    from examples.value_distance_grid import collect


class OneStepPredictor(nn.Module):
    """``z_next = z + MLP([z, a])``: all a user needs to write."""

    def __init__(self, latent_dim: int, action_dim: int, hidden: int = 128):
        super().__init__()
        self.net = nn.Sequential(
            nn.Linear(latent_dim + action_dim, hidden), nn.GELU(), nn.Linear(hidden, latent_dim)
        )

    def forward(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return z + self.net(torch.cat([z, a], dim=-1))


def main(argv: list[str] | None = None) -> dict[str, float]:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--frames", type=int, default=20480)
    args = parser.parse_args(argv)
    torch.manual_seed(0)
    buffer = collect(args.frames)
    encoder = nn.Sequential(nn.Linear(2, 128), nn.GELU(), nn.Linear(128, 32))
    predictor = OneStepPredictor(32, 4)
    pred_loss = JEPAPredictionLoss(encoder, predictor)  # targets: the online latents (PLDM)
    vcreg = VCRegLoss(encoder)
    for loss in (pred_loss, vcreg):
        loss.set_keys(pixels="observation")  # the collector's key for the env's observation
    params = {id(p): p for loss in (pred_loss, vcreg) for p in loss.parameters()}  # shared once
    optimizer = torch.optim.Adam(params.values(), lr=1e-3)
    errors = []
    for _ in range(args.steps):
        batch = buffer.sample()  # [64, 17] windows; "action" is one-hot [64, 17, 4]
        batch["action"] = batch["action"].float()
        out = pred_loss(batch).update(vcreg(batch))
        total = sum(v for k, v in out.items() if k.startswith("loss_"))
        optimizer.zero_grad()
        total.backward()
        optimizer.step()
        # the 16-step error relative to the latents' spread: falls as the model learns
        errors.append(float(out["pred_error_last"] / out["latent_std"].clamp_min(1e-6) ** 2))
    first, last = sum(errors[:20]) / 20, sum(errors[-20:]) / 20
    print(f"16-step prediction error / latent variance: {first:.3f} -> {last:.3f}")
    return {"relative_error_first": first, "relative_error_last": last}


if __name__ == "__main__":
    main()
