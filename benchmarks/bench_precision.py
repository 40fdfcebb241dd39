"""Precision of the encoder on one device, side by side in one process: fp32, TF32 (CUDA) and
bf16 autocast, for its forward (encoding, planning) and forward + backward (training).

    python benchmarks/bench_precision.py --encoder big --frames 256 --threads 2
    python benchmarks/bench_precision.py --device cuda --frames 1088   # a 64 x 17 window batch

bf16 autocast pays on CPUs only with bf16 matrix units (Intel AMX, AVX-512 BF16); on AVX2-only
CPUs it is emulated and much slower. The CPU's flags are printed with the ratio. On CUDA,
``fp32`` turns TF32 off, ``tf32`` is what ``configure_device`` sets for float32 work, and
``bf16`` is autocast over TF32. Frames per second are the best of ``--repeats`` timed calls
(CUDA synchronised before each clock stops).
"""

from __future__ import annotations

import argparse
import time

import torch

from torchrl_jepa.device import (
    autocast,
    bf16_is_fast,
    configure_device,
    cpu_flags,
    describe_device,
    resolve_device,
)
from torchrl_jepa.models import make_encoder


def flags_line() -> str:
    """The CPU flags that decide bf16's speed (and ``bf16=auto``'s choice on a CPU)."""
    wanted = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")
    flags = cpu_flags()
    return ", ".join(f for f in wanted if f in flags) or "none of " + ", ".join(wanted)


def set_tf32(on: bool) -> None:
    torch.backends.cuda.matmul.allow_tf32 = on
    torch.backends.cudnn.allow_tf32 = on


def frames_per_second(encoder, x, mode: str, train: bool, repeats: int) -> float:
    """Frames per second of ``encoder(x)`` (and its backward when ``train``) in ``mode``."""
    device = x.device
    if device.type == "cuda":
        set_tf32(mode != "fp32")

    def call() -> None:
        with torch.set_grad_enabled(train), autocast(device, mode == "bf16"):
            z = encoder(x)
        if train:
            z.float().square().mean().backward()
            encoder.zero_grad(set_to_none=True)

    call()  # warm-up (cudnn picks its kernels)
    best = float("inf")
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        tic = time.perf_counter()
        call()
        if device.type == "cuda":
            torch.cuda.synchronize(device)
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
    ap.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    configure_device(device)
    modes = ("fp32", "tf32", "bf16") if device.type == "cuda" else ("fp32", "bf16")
    encoder = make_encoder(args.encoder).to(device)
    x = torch.randint(0, 256, (args.frames, 2, 64, 64), dtype=torch.uint8, device=device)
    where = describe_device(device)
    if device.type == "cpu":
        where += f"; CPU flags: {flags_line()}"
    print(f"{where}; {args.encoder} encoder, {args.frames} frames, torch {torch.__version__}")
    for train in (False, True):
        encoder.train(train)
        fps = {m: frames_per_second(encoder, x, m, train, args.repeats) for m in modes}
        cells = "   ".join(f"{m} {v:,.0f}" for m, v in fps.items())
        ratios = "   ".join(f"{m}/fp32 {fps[m] / fps['fp32']:.2f}x" for m in modes[1:])
        print(f"{'train (fwd+bwd)' if train else 'forward':<16} frames/s: {cells}   {ratios}")
    if device.type == "cuda":
        set_tf32(True)  # back to configure_device's setting
    print(f"bf16=auto picks {'bf16' if bf16_is_fast(device) else 'fp32'} on this device")


if __name__ == "__main__":
    main()
