"""Training throughput of the encoder + predictor for a JEPA-like step, four precision modes.

One step: encode B x 17 frames of 2x64x64 uint8 random data, roll the predictor open loop over 16
steps from the first latent, MSE against the 16 later latents, backward, Adam step. The modes run
side by side in one process (same seed, same data) so their ratios are comparable:

    fp32, fp32 + channels_last, bf16 autocast, bf16 autocast + channels_last

Usage:
    python benchmarks/bench_train_throughput.py --batch 64 --steps 10 --size big
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch import nn

from torchrl_jepa.models.encoders import count_parameters, make_encoder
from torchrl_jepa.models.predictor import Predictor

MODES = {
    # name: (bf16 autocast, channels_last)
    "fp32": (False, False),
    "fp32+cl": (False, True),
    "bf16": (True, False),
    "bf16+cl": (True, True),
}


def build(size: str, channels_last: bool, seed: int):
    torch.manual_seed(seed)
    encoder = make_encoder(size, in_channels=2, channels_last=channels_last)
    if channels_last:
        encoder = encoder.to(memory_format=torch.channels_last)
    predictor = Predictor(latent_dim=encoder.latent_dim, action_dim=2)
    params = [*encoder.parameters(), *predictor.parameters()]
    return encoder, predictor, torch.optim.Adam(params, lr=1e-4)


def train_step(encoder, predictor, optim, pixels, actions, bf16: bool) -> float:
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        z = encoder(pixels)  # [B, T + 1, D], float32
        z_pred = predictor.rollout(z[:, 0], actions)  # [B, T, D]
    loss = nn.functional.mse_loss(z_pred, z[:, 1:])  # fp32, outside autocast
    optim.zero_grad(set_to_none=True)
    loss.backward()
    optim.step()
    return loss.item()


def bench_mode(args, bf16: bool, channels_last: bool, pixels, actions) -> list[float]:
    encoder, predictor, optim = build(args.size, channels_last, args.seed)
    times = []
    for i in range(args.warmup + args.steps):
        t0 = time.perf_counter()
        train_step(encoder, predictor, optim, pixels, actions, bf16)
        if i >= args.warmup:
            times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64, help="trajectories per step")
    parser.add_argument("--horizon", type=int, default=16, help="predictor steps (frames - 1)")
    parser.add_argument("--steps", type=int, default=10, help="timed steps per mode")
    parser.add_argument("--warmup", type=int, default=2, help="untimed steps per mode")
    parser.add_argument("--size", choices=["big", "small"], default="big")
    parser.add_argument("--threads", type=int, default=2, help="torch.set_num_threads")
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)

    g = torch.Generator().manual_seed(args.seed)
    frames = args.horizon + 1
    pixels = torch.randint(0, 256, (args.batch, frames, 2, 64, 64), dtype=torch.uint8, generator=g)
    actions = torch.randn(args.batch, args.horizon, 2, generator=g)
    images = args.batch * frames

    enc, pred, _ = build(args.size, False, args.seed)
    print(
        f"torch {torch.__version__}, threads {torch.get_num_threads()}, encoder {args.size} "
        f"({count_parameters(enc):,} params) + predictor ({count_parameters(pred):,} params)"
    )
    print(
        f"batch {args.batch} x {frames} frames = {images} images/step, horizon {args.horizon}, "
        f"warmup {args.warmup}, {args.steps} timed steps per mode (median)"
    )
    print(f"{'mode':<10} {'s/step':>8} {'min s':>8} {'images/s':>10} {'vs fp32':>8}")
    base = None
    for name in args.modes:
        bf16, cl = MODES[name]
        times = bench_mode(args, bf16, cl, pixels, actions)
        med = statistics.median(times)
        if base is None and name == "fp32":
            base = med
        ratio = f"{base / med:7.2f}x" if base is not None else "     n/a"
        print(f"{name:<10} {med:8.3f} {min(times):8.3f} {images / med:10.0f} {ratio:>8}")


if __name__ == "__main__":
    main()
