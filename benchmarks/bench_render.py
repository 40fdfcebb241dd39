"""Wall rasterizer throughput: the library's windowed renderer against a naive full-frame one.

    python benchmarks/bench_render.py [--frames 100000] [--threads 2]

Prints frames/s of both, side by side in one run, and their ratio.
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_jepa.tasks.wall import sim as wall


def naive_render(positions: torch.Tensor, layouts: torch.Tensor) -> torch.Tensor:
    """Every pixel of every frame: 255 exp(-d^2 / 2 sigma^2) over the full 64 x 64 grid."""
    grid = torch.arange(wall.SIZE, dtype=torch.float32)
    gx = torch.exp(-((grid - positions[:, 0:1]) ** 2) / (2 * wall.BLOB_SIGMA**2))
    gy = torch.exp(-((grid - positions[:, 1:2]) ** 2) / (2 * wall.BLOB_SIGMA**2))
    blob = (gy[:, :, None] * gx[:, None, :] * 255).round().to(torch.uint8)
    return torch.stack([blob, wall.render_walls(layouts)], 1)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--frames", type=int, default=100_000)
    ap.add_argument(
        "--chunk", type=int, default=10_000, help="frames per naive call (bounds its memory)"
    )
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    layouts = wall.sample_layouts(args.frames, g)
    positions = wall.sample_free_positions(layouts, g)
    out = torch.empty(args.frames, 2, wall.SIZE, wall.SIZE, dtype=torch.uint8)

    def ours():
        wall.render(positions, layouts, out=out)

    def naive():
        for s in range(0, args.frames, args.chunk):
            out[s : s + args.chunk] = naive_render(
                positions[s : s + args.chunk], layouts[s : s + args.chunk]
            )

    rates = {}
    for _ in range(args.reps):  # interleaved, best of reps
        for name, fn in (("windowed (library)", ours), ("naive full frame", naive)):
            t = time.perf_counter()
            fn()
            rates[name] = max(rates.get(name, 0.0), args.frames / (time.perf_counter() - t))
    print(
        f"Wall rasterizer, {args.frames} frames of 2 x 64 x 64 uint8, {args.threads} threads (best of {args.reps})"
    )
    for name, rate in rates.items():
        print(f"  {name:20s} {rate:12,.0f} frames/s")
    print(
        f"  ratio windowed / naive: {rates['windowed (library)'] / rates['naive full frame']:.1f}x"
    )


if __name__ == "__main__":
    main()
