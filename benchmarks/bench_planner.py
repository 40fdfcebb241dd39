"""Planner throughput: imagined transitions per second, measured side by side in one run.

On one :class:`LatentGoalEnv` with the full-size predictor (512-d latent, 1.3M parameters,
``Linear(514, 1024)-LN-ReLU-Linear(1024, 512)-LN-ReLU-Linear(512, 512)``) and a Euclidean planning
distance, for every (setting, precision):

* ``ours``        -- :class:`torchrl_jepa.planners.mppi.MPPIPlanner.plan` (fused imagination,
  no autograd, row chunks);
* ``stock``       -- ``torchrl.modules.MPPIPlanner`` called as TorchRL ships it (autograd on),
  with an advantage module that sums the rewards and subtracts the per-problem max so that
  ``exp`` does not overflow to NaN; inverse temperature ``1 / λ``, ``top_k = K``;
* ``stock_nograd`` -- the same under ``torch.no_grad()`` (how it should be called);
* ``raw``         -- a bare loop of predictor calls of the same shapes (the roofline).

A transition is one predictor step of one candidate: ``E * K * H * iterations`` per call.
Precisions: ``fp32`` and ``bf16`` (a bf16 copy of the predictor weights, distances in fp32).

Usage:
    python benchmarks/bench_planner.py                       # WB preset (E=1), small (E=1, 10)
    python benchmarks/bench_planner.py --reps 3 --threads 2 --settings wb small:10
    python benchmarks/bench_planner.py --distance iqe --settings cpu:50 --methods ours raw
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import MPPIPlanner as StockMPPIPlanner

from torchrl_jepa.device import configure_device, describe_device, resolve_device
from torchrl_jepa.envs.latent import LatentGoalEnv, default_chunk_size
from torchrl_jepa.models.distances import make_distance
from torchrl_jepa.models.predictor import Predictor
from torchrl_jepa.planners.mppi import MPPIPlanner, get_config

WB_BOUND = 3.6


class NormalisedReturn(nn.Module):
    """Advantage for the stock planner: the return, minus its max over the candidate dim."""

    def forward(self, td):
        reward = td.get(("next", "reward"))  # [*B, K, H, 1]
        ret = reward.sum(-2, keepdim=True)
        ret = ret - ret.amax(dim=-3, keepdim=True)
        td.set("advantage", ret.expand_as(reward))
        return td


def settings_from_args(specs: list[str]) -> list[tuple[str, int, int, int]]:
    """``"wb"`` / ``"small"`` / ``"cpu"`` (scale=cpu's K, H), each optionally ``":E"`` ->
    (name, E, K, H)."""
    out = []
    for spec in specs:
        name, _, e = spec.partition(":")
        e = int(e) if e else 1
        if name == "wb":
            cfg = get_config("wall_wb")
            out.append(
                (
                    f"wb (K={cfg.num_samples}, H={cfg.horizon}) E={e}",
                    e,
                    cfg.num_samples,
                    cfg.horizon,
                )
            )
        elif name == "small":
            out.append((f"small (K=200, H=32) E={e}", e, 200, 32))
        elif name == "cpu":
            out.append((f"cpu (K=500, H=64) E={e}", e, 500, 64))
        else:
            raise ValueError(f"unknown setting {spec!r}: use wb[:E], small[:E] or cpu[:E]")
    return out


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def timed_round_robin(jobs: dict, reps: int, warmup: int, device: torch.device) -> dict:
    """Median seconds per call of each ``(setup, fn)`` job; jobs are interleaved (one call of each
    per round, ``setup`` untimed) so that load drifts on a shared machine hit all of them alike
    (CUDA work is synchronised before the clock stops)."""
    for setup, fn in jobs.values():
        for _ in range(warmup):
            setup()
            fn()
    times: dict = {name: [] for name in jobs}
    for _ in range(reps):
        for name, (setup, fn) in jobs.items():
            setup()
            _sync(device)
            t0 = time.perf_counter()
            fn()
            _sync(device)
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(t) for name, t in times.items()}


CHUNKED = ("ours", "raw")  # the methods that imagine in row chunks


def method_names(methods: list[str], chunk_sizes: list[int]) -> list[str]:
    """``ours`` / ``raw`` once per chunk size (``ours@4096``) when several are compared."""
    if len(chunk_sizes) == 1:
        return list(methods)
    return [
        n for m in methods for n in ([f"{m}@{c}" for c in chunk_sizes] if m in CHUNKED else [m])
    ]


def make_methods(env: LatentGoalEnv, e: int, k: int, h: int, chunk_size: int, seed: int) -> dict:
    """The four callables of one setting, each planning (or imagining) E x K x H transitions."""
    z, goal = torch.randn(e, 512, device=env.device), torch.randn(e, 512, device=env.device)
    ours = MPPIPlanner(env, "wall_wb", num_samples=k, horizon=h, seed=seed, chunk_size=chunk_size)
    stock = StockMPPIPlanner(
        env,
        NormalisedReturn(),
        temperature=1.0 / ours.config.temperature,
        planning_horizon=h,
        optim_steps=1,
        num_candidates=k,
        top_k=k,
    )
    td = TensorDict({"latent": z, "goal_latent": goal}, [e], device=env.device)
    rows = e * k
    z_rows = z[:, None].expand(e, k, 512).reshape(rows, 512)
    actions = torch.rand(rows, h, 2, device=env.device) * 2 - 1

    def raw_loop():
        with torch.no_grad():
            pred, dtype = env.planning_predictor, env.predictor_dtype
            for s in range(0, rows, chunk_size):
                zc = z_rows[s : s + chunk_size]
                ac = actions[s : s + chunk_size]
                if dtype is not None:
                    zc, ac = zc.to(dtype), ac.to(dtype)
                for t in range(h):
                    zc = pred(zc, ac[:, t])

    def stock_nograd():
        with torch.no_grad():
            stock(td.clone())

    return {
        "ours": lambda: ours.plan(z, goal),
        "stock": lambda: stock(td.clone()),
        "stock_nograd": stock_nograd,
        "raw": raw_loop,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--settings", nargs="+", default=["wb", "small", "small:10"])
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"])
    parser.add_argument("--methods", nargs="+", default=["ours", "stock", "stock_nograd", "raw"])
    parser.add_argument("--reps", type=int, default=2)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument(
        "--chunk-size",
        type=int,
        nargs="+",
        default=None,
        help="rows per chunk of ours and raw; several are compared side by side (default: the"
        " device's, 4096 on a CPU, 131072 on CUDA)",
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--distance", choices=("euclidean", "iqe"), default="euclidean", help="planning cost"
    )
    parser.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    device = resolve_device(args.device)
    configure_device(device)

    predictor = Predictor(latent_dim=512, action_dim=2).eval().to(device)
    n_params = sum(p.numel() for p in predictor.parameters())
    distance = make_distance(args.distance, 512).to(device)
    env = LatentGoalEnv(predictor, distance, 512, action_bound=WB_BOUND, device=device)
    chunk_sizes = args.chunk_size or [default_chunk_size(device)]
    methods = method_names(args.methods, chunk_sizes)
    print(
        f"device {describe_device(device)}; "
        f"predictor {n_params:,} params, latent 512, {args.distance} cost, threads {torch.get_num_threads()}, "
        f"torch {torch.__version__}, reps {args.reps} (median; methods and precisions interleaved), warmup {args.warmup}, "
        f"chunk {' '.join(map(str, chunk_sizes))}"
    )
    print("imagined transitions per second (E problems x K samples x H steps per call)")
    print(f"{'setting':<30} {'prec':<5} " + " ".join(f"{m:>13}" for m in methods))
    results: dict[tuple[str, str, str], float] = {}
    labels = []
    for label, e, k, h in settings_from_args(args.settings):
        labels.append(label)
        n_transitions = e * k * h
        fns = make_methods(env, e, k, h, chunk_sizes[0], args.seed)
        if len(chunk_sizes) > 1:  # ours / raw once per chunk size, the others once
            for c in chunk_sizes:
                per_chunk = make_methods(env, e, k, h, c, args.seed)
                fns.update({f"{m}@{c}": per_chunk[m] for m in CHUNKED})
        jobs = {
            (prec, m): (
                lambda p=prec: env.set_predictor_dtype(torch.bfloat16 if p == "bf16" else None),
                fns[m],
            )
            for prec in args.precisions
            for m in methods
        }
        secs = timed_round_robin(jobs, args.reps, args.warmup, device)
        for prec in args.precisions:
            for m in methods:
                results[label, prec, m] = n_transitions / secs[prec, m]
            row = " ".join(f"{results[label, prec, m]:>13,.0f}" for m in methods)
            print(f"{label:<30} {prec:<5} {row}", flush=True)

    def ratio(label, a, pa, b, pb):
        ra, rb = results.get((label, pa, a)), results.get((label, pb, b))
        return f"{ra / rb:>6.2f}" if ra and rb else f"{'-':>6}"

    if len(chunk_sizes) > 1:  # each chunk size against the first, per setting and precision
        print(f"\nours@chunk / ours@{chunk_sizes[0]}")
        for label in labels:
            for prec in args.precisions:
                cells = [
                    f"{c}: {ratio(label, f'ours@{c}', prec, f'ours@{chunk_sizes[0]}', prec).strip()}"
                    for c in chunk_sizes[1:]
                ]
                print(f"  {label:<30} {prec:<5} " + "   ".join(cells))
        return
    print("\nratios (targets: ours >= 3x stock, ours >= 0.70 x raw)")
    cols = [
        ("ours/stock fp32", ("ours", "fp32", "stock", "fp32")),
        ("ours/stock bf16", ("ours", "bf16", "stock", "bf16")),
        ("ours bf16/stock fp32", ("ours", "bf16", "stock", "fp32")),
        ("ours/stock_nograd fp32", ("ours", "fp32", "stock_nograd", "fp32")),
        ("ours/stock_nograd bf16", ("ours", "bf16", "stock_nograd", "bf16")),
        ("ours/raw fp32", ("ours", "fp32", "raw", "fp32")),
        ("ours/raw bf16", ("ours", "bf16", "raw", "bf16")),
    ]
    for label in labels:
        print(f"  {label}")
        for name, key in cols:
            print(f"    {name:<24} {ratio(label, *key)}")
    env.set_predictor_dtype(None)


if __name__ == "__main__":
    main()
