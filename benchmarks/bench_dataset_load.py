"""Load time of an offline dataset under each verification mode, against a training step.

    python benchmarks/bench_dataset_load.py --num-trajectories 1000 --threads 2

Generates a WB dataset (or reads ``--path``), then times ``load_dataset(path, verify=...)`` for
``size``, ``fast`` (the default) and ``full`` (best of ``--repeats``; the page cache is warm, as
it is for a dataset the recipe just generated or read), and one training step of the
``scale=default`` encoder (small encoder, fp32, 64 windows of 17 frames, forward + backward) in
the same process, so the ratio says what the check costs in training steps.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from torchrl_jepa.data import VERIFY_MODES, load_dataset
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.models import make_encoder


def best_seconds(fn, repeats: int) -> float:
    best = float("inf")
    for _ in range(repeats):
        tic = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - tic)
    return best


def encoder_step_seconds(repeats: int) -> float:
    encoder = make_encoder("small", in_channels=2)
    optim = torch.optim.Adam(encoder.parameters(), lr=1e-4)
    pixels = torch.randint(0, 256, (64, 17, 2, 64, 64), dtype=torch.uint8)

    def step():
        loss = encoder(pixels).square().mean()
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()

    step()  # warm-up
    return best_seconds(step, repeats)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--path", type=Path, default=None, help="an existing dataset to load")
    ap.add_argument("--num-trajectories", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = args.path
        if path is None:
            path = Path(tmp) / "wb"
            generate_dataset("wb", path, num_trajectories=args.num_trajectories, progress=False)
        ds = load_dataset(path, verify="size")
        size = sum(a["bytes"] for a in ds.meta["arrays"].values())
        times = {
            mode: best_seconds(lambda m=mode: load_dataset(path, verify=m), args.repeats)
            for mode in VERIFY_MODES
        }
    step = encoder_step_seconds(args.repeats)
    print(
        f"dataset: {ds.num_trajectories} trajectories, {size / 2**20:.0f} MiB; {args.threads} threads"
    )
    print(f"one scale=default encoder training step: {step:.3f} s")
    for mode, seconds in times.items():
        print(
            f"  load verify={mode:<4}  {seconds:7.3f} s  = {seconds / step:6.2f} training steps"
            f"  ({size / 2**20 / seconds:,.0f} MiB/s)"
        )


if __name__ == "__main__":
    main()
