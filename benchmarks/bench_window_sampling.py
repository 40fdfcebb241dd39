"""Window sampling from an offline Wall dataset: TorchRL's ``TensorStorage`` (advanced indexing)
against :class:`~torchrl_jepa.data.storage.FrameStorage` (``index_select``), side by side.

    python benchmarks/bench_window_sampling.py [--trajectories 1000] [--threads 1] [--reps 20]

Both buffers sample the same 64 x 17 windows (same sampler, same generator seed); the median
seconds per ``sample()`` are measured interleaved, with the gather alone reported too. On a GPU
node the sampled batch is what each training step waits for before its copy to the device.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import torch
from torchrl.data import TensorStorage

from torchrl_jepa.data.storage import FrameStorage, gather
from torchrl_jepa.device import describe_device
from torchrl_jepa.generate import generate_dataset


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--trajectories", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--reps", type=int, default=20)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        data = generate_dataset("wb", Path(tmp) / "wb", args.trajectories, progress=False)
        buffers = {}
        for name, cls in (("TensorStorage", TensorStorage), ("FrameStorage", FrameStorage)):
            rb = data.replay_buffer(64, 17, generator=torch.Generator().manual_seed(0))
            rb._storage = cls(data.data)  # the same buffer, only the storage differs
            buffers[name] = rb
        a, b = buffers["TensorStorage"].sample(), buffers["FrameStorage"].sample()
        assert all(torch.equal(a[k], b[k]) for k in a.keys(True, True)), "different windows"
        fast = buffers["FrameStorage"]
        (index,), _ = fast._sampler.sample(fast._storage, 64 * 17)  # one batch's [64, 17] index
        jobs = {
            **{f"sample() {n}": rb.sample for n, rb in buffers.items()},
            "gather: advanced indexing": lambda: data.data[index],
            "gather: index_select": lambda: gather(data.data, index),
        }
        times = {name: [] for name in jobs}
        for _ in range(args.reps):
            for name, fn in jobs.items():
                tic = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - tic)
    med = {name: statistics.median(t) for name, t in times.items()}
    frames_mb = 64 * 17 * 2 * 64 * 64 / 1e6
    print(
        f"{args.trajectories} WB trajectories, 64 x 17 windows ({frames_mb:.1f} MB of uint8 frames),"
        f" {describe_device(torch.device('cpu'))}, median of {args.reps}"
    )
    for name, sec in med.items():
        print(f"  {name:<28} {sec * 1e3:8.2f} ms")
    print(
        f"FrameStorage / TensorStorage sample(): {med['sample() TensorStorage'] / med['sample() FrameStorage']:.1f}x faster;"
        f" gather alone {med['gather: advanced indexing'] / med['gather: index_select']:.1f}x"
    )


if __name__ == "__main__":
    main()
