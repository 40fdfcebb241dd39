"""bf16 autocast vs fp32 for the encoder's forward on this CPU, side by side in one process.

    python benchmarks/bench_precision.py --encoder big --frames 256 --threads 2

bf16 autocast pays only on CPUs with bf16 matrix units (Intel AMX, AVX-512 BF16); on AVX2-only
CPUs it is emulated and much slower. The CPU's flags are printed with the ratio.
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_jepa.device import bf16_is_fast, cpu_flags
from torchrl_jepa.models import make_encoder


def flags_line() -> str:
    """The CPU flags that decide bf16's speed (and ``bf16=auto``'s choice)."""
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")
    flags = cpu_flags()
    return ", ".join(f for f in wanted if f in flags) or "none of " + ", ".join(wanted)


def frames_per_second(encoder, x, bf16: bool, repeats: int) -> float:
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        encoder(x[:8])  # warm-up
        best = float("inf")
        for _ in range(repeats):
            tic = time.perf_counter()
            encoder(x)
            best = min(best, time.perf_counter() - tic)
    return len(x) / best


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--encoder", default="big", choices=("tiny", "small", "big"))
    ap.add_argument("--frames", type=int, default=256)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    encoder = make_encoder(args.encoder).eval()
    x = torch.randint(0, 256, (args.frames, 2, 64, 64), dtype=torch.uint8)
    fp32 = frames_per_second(encoder, x, False, args.repeats)
    bf16 = frames_per_second(encoder, x, True, args.repeats)
    print(
        f"CPU flags: {flags_line()}; {args.threads} threads; {args.encoder} encoder, {args.frames} frames"
    )
    print(
        f"fp32 {fp32:,.0f} frames/s, bf16 autocast {bf16:,.0f} frames/s: bf16/fp32 = {bf16 / fp32:.2f}x"
        f"; bf16=auto picks {'bf16' if bf16_is_fast(torch.device('cpu')) else 'fp32'} here"
    )


if __name__ == "__main__":
    main()
