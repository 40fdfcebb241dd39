"""IQE union-length kernels side by side: forward + backward (training) and forward-only
without autograd (planning) times.

    python benchmarks/bench_iqe.py [--pairs 17408] [--components 64] [--dims 8] [--threads 2]

Kernels (all exact):
  sweep   sort the 2k endpoints, cumulative coverage (the notes' sweep line)
  starts  sort the k starts only; union = sum_j relu(y_j - max(x_j, max_{i<j} y_i)) (cummax)
  pairs   no sort: the same formula with "i before j" decided by pairwise comparisons, O(k^2)
  network the starts formula with a Batcher sorting network of elementwise min/max/where
"""

from __future__ import annotations

import argparse
import time

import torch

# the two kernels the library ships (with autograd: sweep; without: network)
from torchrl_jepa.models.distances import _union_network as network
from torchrl_jepa.models.distances import _union_sweep as sweep


def starts(x, y):
    y = torch.maximum(x, y)  # empty intervals become [x, x]: no length, never extend the front
    xs, order = torch.sort(x, -1)
    ys = torch.gather(y, -1, order)
    front = torch.cummax(ys, -1).values
    prev = torch.cat([torch.full_like(front[..., :1], -torch.inf), front[..., :-1]], -1)
    return torch.relu(ys - torch.maximum(xs, prev)).sum(-1)


def pairs(x, y):
    y = torch.maximum(x, y)
    k = x.shape[-1]
    xi, xj = x[..., :, None], x[..., None, :]  # i before j: x_i < x_j, ties broken by index
    before = (xi < xj) | ((xi == xj) & torch.ones(k, k, dtype=torch.bool).triu(1))
    prev = torch.where(before, y[..., :, None], torch.full_like(xi, -torch.inf)).amax(-2)
    return torch.relu(y - torch.maximum(x, prev)).sum(-1)


KERNELS = {"sweep": sweep, "starts": starts, "pairs": pairs, "network": network}


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--pairs", type=int, default=64 * 16 * 17, help="(state, goal) pairs (B*T*N)")
    ap.add_argument("--components", type=int, default=64)
    ap.add_argument("--dims", type=int, default=8)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    shape = (args.pairs, args.components, args.dims)
    x0, y0 = torch.randn(shape, generator=g), torch.randn(shape, generator=g)
    ref = sweep(x0.double(), y0.double())
    train, plan = {}, {}
    for name, fn in KERNELS.items():
        assert torch.allclose(fn(x0.double(), y0.double()), ref, atol=1e-9), (
            f"{name} disagrees with sweep"
        )
        best, best_fwd = [], []
        for _ in range(args.reps):
            x, y = x0.clone().requires_grad_(), y0.clone().requires_grad_()
            t = time.perf_counter()
            fn(x, y).sum().backward()
            best.append(time.perf_counter() - t)
            with torch.no_grad():
                t = time.perf_counter()
                fn(x0, y0)
                best_fwd.append(time.perf_counter() - t)
        train[name] = sorted(best)[len(best) // 2]
        plan[name] = sorted(best_fwd)[len(best_fwd) // 2]
    print(
        f"IQE union length, {args.pairs} pairs x {args.components} components x {args.dims} dims, "
        f"{args.threads} threads (median of {args.reps})"
    )
    print(
        f"  {'kernel':7s} {'fwd+bwd':>10s} {'vs sweep':>9s} {'fwd no-grad':>12s} {'vs sweep':>9s}"
    )
    for name in KERNELS:
        print(
            f"  {name:7s} {train[name] * 1e3:8.1f}ms {train['sweep'] / train[name]:8.2f}x "
            f"{plan[name] * 1e3:10.1f}ms {plan['sweep'] / plan[name]:8.2f}x"
        )
    print("torchrl_jepa.models.IQE uses sweep with autograd and network without.")


if __name__ == "__main__":
    main()
