"""IQE union-length kernels side by side: forward + backward (training) and forward-only
without autograd (planning) times, on independent pairs and on goals shared by many states.

    python benchmarks/bench_iqe.py [--pairs 16000] [--components 64] [--dims 8] [--threads 2]

Kernels (all exact):
  sweep    sort the 2k endpoints, cumulative coverage (the notes' sweep line; reference)
  ends     the library's: sort the k ends only, union = sum_j relu(min(y_(j), min_{i<j} x_(i)) - x_(j));
           the goal is sorted before it is broadcast, so a shared goal is sorted once
  network  sort the k starts with a Batcher sorting network of elementwise min/max/where, then
           sum_j relu(y_j - max(x_j, max_{i<j} y_i)) (the library's no-grad kernel before `ends`)
  starts   the same formula after torch.sort of the starts (cummax)

"shared goals" mirrors planning: each goal row is compared with the latents of 4 horizon steps
(the latent env's distance block), x [4, P/4, K, k] against y [1, P/4, K, k].
"""

from __future__ import annotations

import argparse
import functools
import time

import torch

from torchrl_jepa.models.distances import _union_ends as ends
from torchrl_jepa.models.distances import _union_sweep


def sweep(x, y):
    return _union_sweep(*torch.broadcast_tensors(x, y))


def starts(x, y):
    x, y = torch.broadcast_tensors(x, y)
    y = torch.maximum(x, y)  # empty intervals become [x, x]: no length, never extend the front
    xs, order = torch.sort(x, -1)
    ys = torch.gather(y, -1, order)
    front = torch.cummax(ys, -1).values
    prev = torch.cat([torch.full_like(front[..., :1], -torch.inf), front[..., :-1]], -1)
    return torch.relu(ys - torch.maximum(xs, prev)).sum(-1)


@functools.cache
def _batcher_pairs(n: int) -> tuple[tuple[int, int], ...]:
    pairs, p = [], 1
    while p < n:
        k = p
        while k >= 1:
            for j in range(k % p, n - k, 2 * k):
                for i in range(min(k, n - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p):
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return tuple(pairs)


def network(x, y):
    x, y = torch.broadcast_tensors(x, y)
    ends_ = torch.maximum(x, y)
    s = list(x.movedim(-1, 0).contiguous().unbind(0))
    e = list(ends_.movedim(-1, 0).contiguous().unbind(0))
    for a, b in _batcher_pairs(len(s)):
        swap = s[a] > s[b]
        s[a], s[b] = torch.minimum(s[a], s[b]), torch.maximum(s[a], s[b])
        e[a], e[b] = torch.where(swap, e[b], e[a]), torch.where(swap, e[a], e[b])
    total, front = e[0] - s[0], e[0]
    for s_j, e_j in zip(s[1:], e[1:], strict=True):
        total = total + torch.relu(e_j - torch.maximum(s_j, front))
        front = torch.maximum(front, e_j)
    return total


KERNELS = {"sweep": sweep, "ends": ends, "network": network, "starts": starts}


def median_time(fn, reps: int) -> float:
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return sorted(times)[len(times) // 2]


def measure(x0: torch.Tensor, y0: torch.Tensor, reps: int) -> dict[str, tuple[float, float]]:
    ref = sweep(x0.double(), y0.double())
    out = {}
    for name, fn in KERNELS.items():
        assert torch.allclose(fn(x0.double(), y0.double()), ref, atol=1e-9), name

        def train(fn=fn):
            fn(x0.clone().requires_grad_(), y0.clone().requires_grad_()).sum().backward()

        def plan(fn=fn):
            with torch.no_grad():
                fn(x0, y0)

        out[name] = (median_time(train, reps), median_time(plan, reps))
    return out


def main():
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--pairs", type=int, default=16000, help="(state, goal) pairs")
    ap.add_argument("--components", type=int, default=64)
    ap.add_argument("--dims", type=int, default=8)
    ap.add_argument("--reps", type=int, default=5)
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    comp = (args.components, args.dims)
    rows = args.pairs // 4
    cases = {
        "independent pairs": (
            torch.randn(args.pairs, *comp, generator=g),
            torch.randn(args.pairs, *comp, generator=g),
        ),
        "shared goals": (
            torch.randn(4, rows, *comp, generator=g),
            torch.randn(1, rows, *comp, generator=g),
        ),
    }
    print(
        f"IQE union length, {args.pairs} pairs x {args.components} components x {args.dims} dims, "
        f"{args.threads} threads (median of {args.reps})"
    )
    for case, (x0, y0) in cases.items():
        res = measure(x0, y0, args.reps)
        print(f"{case}:")
        print(
            f"  {'kernel':8s} {'fwd+bwd':>10s} {'vs sweep':>9s} {'fwd no-grad':>12s} {'vs sweep':>9s}"
        )
        for name, (train, plan) in res.items():
            print(
                f"  {name:8s} {train * 1e3:8.1f}ms {res['sweep'][0] / train:8.2f}x "
                f"{plan * 1e3:10.1f}ms {res['sweep'][1] / plan:8.2f}x"
            )
        print(f"  ends vs network (no-grad): {res['network'][1] / res['ends'][1]:.2f}x")
    print("torchrl_jepa.models.IQE uses ends (with autograd, and in place without).")


if __name__ == "__main__":
    main()
