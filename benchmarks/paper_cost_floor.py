"""What one ``scale=paper`` Wall run computes, what it costs on this machine, and the least it can
cost on a GPU.

    python benchmarks/paper_cost_floor.py [--task wb] [--approach VF_quasi] [--threads 2]
    python benchmarks/paper_cost_floor.py --device cuda     # unit times measured on the GPU

The run's own models and settings are composed from the recipe's config (``scale=paper``). For
one training step of each phase, one MPPI call and one encoded frame this counts the
floating-point operations (``torch.utils.flop_counter``), the aten operations that launch work (a
GPU kernel each, at least; views excluded) and the host syncs, and times them here (median of
``--repeats``, CUDA synchronised before each clock stops). A full run multiplies them by its counts: the steps of each phase, and for the
evaluation ``episodes / eval.chunk`` chunks of episodes, each replanning every
``replan_every`` steps for the whole episode length with the horizon clipped at the end (an upper
bound: a chunk stops early only when all of its episodes have succeeded).

It prints, per part and for the run:
* the projection of this machine's wall-clock (unit times measured here x counts);
* a GPU floor, ``max(FLOPs / --peak-tflops, launches x --launch-us)``: the time no GPU of that
  peak and launch latency can beat (798 TFLOP/s: an 8192^3 bf16 matrix product on this
  workplace's H100; 5 us: a typical CUDA launch from PyTorch). A lower bound, not a
  measurement: small kernels run far below peak. ``bash benchmarks/gpu_check.sh`` measures.
"""

from __future__ import annotations

import argparse
import math
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir
from torch.utils._python_dispatch import TorchDispatchMode
from torch.utils.flop_counter import flop_registry

from torchrl_jepa.device import describe_device
from torchrl_jepa.envs.latent import default_chunk_size
from torchrl_jepa.experiment import load_config
from torchrl_jepa.experiment.build import make_encode, make_models, make_planner, make_trainer
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.training import WindowSampler

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"
NO_KERNEL = {
    "detach",
    "alias",
    "lift_fresh",
    "_local_scalar_dense",
    "set_",
    "empty",
    "_unsafe_view",
}


class Counter(TorchDispatchMode):
    """Counts FLOPs (``torch.utils.flop_counter``'s formulas: matmuls and convolutions), aten
    operations that launch work (not views) and host syncs (``.item()``). Unlike
    ``FlopCounterMode`` it tracks no modules (whose tracker fails on TensorDict modules)."""

    def __init__(self, exclude: set[int] = frozenset()) -> None:
        super().__init__()
        self.flops = self.ops = self.syncs = 0
        self.exclude = exclude  # ids of tensors whose reads are no syncs (CPU step counters)

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        out = func(*args, **kwargs)
        packet = func.overloadpacket
        if packet in flop_registry:
            self.flops += flop_registry[packet](*args, **kwargs, out_val=out)
        name = packet.__name__
        if name == "_local_scalar_dense":
            self.syncs += id(args[0]) not in self.exclude
        elif not func.is_view and name not in NO_KERNEL:
            self.ops += 1
        return out


@dataclass
class Unit:
    """One repeated piece of work: its counts per call and its median seconds here."""

    flops: float
    ops: int
    syncs: int
    seconds: float


def measure(fn, repeats: int, device: torch.device, exclude=lambda: set()) -> Unit:
    """Counts of one ``fn()`` call (after a warm-up call) and its median time over ``repeats``;
    ``exclude()`` names the tensors whose ``.item()`` is no sync."""

    def sync() -> None:
        if device.type == "cuda":
            torch.cuda.synchronize(device)

    fn()
    with Counter(exclude()) as counter:
        fn()
    times = []
    for _ in range(repeats):
        sync()
        tic = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - tic)
    return Unit(counter.flops, counter.ops, counter.syncs, statistics.median(times))


def floor(flops: float, launches: float, peak_tflops: float, launch_us: float) -> float:
    """Seconds no GPU of this peak and launch latency can beat."""
    return max(flops / (peak_tflops * 1e12), launches * launch_us * 1e-6)


def hours(seconds: float) -> str:
    if seconds < 60:
        return f"{seconds:.1f} s"
    return f"{seconds / 3600:,.1f} h" if seconds >= 3600 else f"{seconds / 60:,.1f} min"


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--task", default="wb", choices=("ws", "wb"))
    ap.add_argument("--approach", default="VF_quasi")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--peak-tflops", type=float, default=798.0)
    ap.add_argument("--launch-us", type=float, default=5.0)
    ap.add_argument("--device", default="cpu", help="where the unit times are measured")
    ap.add_argument("--plan-problems", type=int, default=None, help="problems per timed plan call")
    ap.add_argument("--runs", type=int, default=60, help="Wall runs of Table 2 (10 x 2 x 3)")
    ap.add_argument("overrides", nargs="*", help="more recipe overrides, e.g. train.bf16=false")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(
            config_name="offline_vf_jepa",
            overrides=[
                "scale=paper",
                f"task={args.task}",
                f"approach={args.approach}",
                f"device={args.device}",
                *args.overrides,
            ],
        )
    run = load_config(cfg)
    device = run.device
    torch.manual_seed(0)
    models = make_models(run)
    trainer = make_trainer(run, models)
    t = run.train

    units: dict[str, tuple[Unit, float]] = {}  # name -> (unit, count in one run)
    with tempfile.TemporaryDirectory() as tmp:
        data = generate_dataset(
            args.task, Path(tmp) / "d", num_trajectories=16, seed=0, progress=False
        )
        gen = torch.Generator().manual_seed(0)
        sampler = WindowSampler(
            trainer, data, t.batch_size, t.slice_len, generator=gen, bf16=t.bf16, progress=False
        )

        def adam_steps() -> set[int]:  # on CUDA too, Adam counts its steps in CPU tensors
            return {id(state["step"]) for state in trainer.optimizer.state.values()}

        for index, phase in enumerate(trainer.phases):
            trainer.phase_index, trainer.step_in_phase = index, 0
            trainer._start_phase()
            for group in trainer.optimizer.param_groups:  # Adam as on CUDA: multi-tensor
                group["foreach"] = True  # kernels, not a loop of per-parameter ones (CPU's)
            batch = sampler()
            unit = measure(lambda b=batch: trainer.train_step(b), args.repeats, device, adam_steps)
            units[f"train: {phase.name} step"] = (unit, phase.steps)
        frames = data.data["pixels"][: run.eval.chunk]

    encode = make_encode(models.encoder, run.planner.bf16)
    planner = make_planner(run, models.predictor, models.planning_distance, seed=0)
    horizon, k = planner.horizon, planner.num_samples
    episode_length, every, chunk = run.task.episode_length, run.eval.replan_every, run.eval.chunk
    chunks = math.ceil(run.eval.episodes / chunk)
    # the horizons of the calls of one chunk of episodes: min(H, L - t) at t = 0, r, 2r, ...
    horizons = [min(horizon, episode_length - s) for s in range(0, episode_length, every)]
    d = run.model.latent_size  # the flat latent, or the spatial map flattened
    # measured on E problems per call (default: a whole chunk of episodes on CUDA, where
    # batching is the point; one on a CPU, where time is linear in the problems); FLOPs and
    # time grow with problems x horizon, launches with the row chunks of a call and the horizon
    e = args.plan_problems or (chunk if device.type == "cuda" else 1)
    z, goal = torch.randn(e, d, device=device), torch.randn(e, d, device=device)
    full = measure(lambda: planner.plan(z, goal), args.repeats, device)
    one = measure(lambda: planner.plan(z, goal, horizon=1), args.repeats, device)
    per_step = Unit(
        (full.flops - one.flops) / (horizon - 1),
        round((full.ops - one.ops) / (horizon - 1)),
        0,
        (full.seconds - one.seconds) / (horizon - 1),
    )
    encode_unit = measure(lambda: encode(frames), args.repeats, device)

    def plan_cost(rows_per_chunk: int) -> tuple[float, float, float]:
        """FLOPs, launches and seconds-here of one run's planning with this chunk size."""
        measured_chunks = math.ceil(e / max(1, planner.chunk_rows // k))
        launch_scale = math.ceil(chunk / max(1, rows_per_chunk // k)) / measured_chunks
        flops = launches = seconds = 0.0
        for h in horizons:
            steps = h - 1
            flops += chunk / e * (one.flops + steps * per_step.flops)
            seconds += chunk / e * (one.seconds + steps * per_step.seconds)
            launches += launch_scale * (one.ops + steps * per_step.ops)
        return flops * chunks, launches * chunks, seconds * chunks

    calls = len(horizons) * chunks
    encode_count = calls + chunks  # the current frames at each call, the goals once per chunk
    print(
        f"scale=paper, {run.task.name}, {run.approach.name}: "
        + " + ".join(f"{p.name} {p.steps} steps" for p in trainer.phases)
        + f" of {t.batch_size} x {t.slice_len} frames; eval {run.eval.episodes} episodes of"
        f" {episode_length} steps, {chunk} at a time, replanning every {every}"
        f" (K={k}, H={horizon}, {run.planner.preset}); measured on {describe_device(device)},"
        f" train.bf16={t.bf16}, planner.bf16={run.planner.bf16}"
    )
    print(
        f"\n{'part':<34} {'GFLOP/unit':>11} {'ops/unit':>9} {'syncs':>6} {'s/unit here':>12}"
        f" {'units/run':>10}"
    )
    for name, (unit, count) in units.items():
        print(
            f"{name:<34} {unit.flops / 1e9:>11,.1f} {unit.ops:>9,} {unit.syncs:>6}"
            f" {unit.seconds:>12.3f} {count:>10,}"
        )
    print(
        f"{f'plan: {e} problem(s), horizon 1':<34} {one.flops / 1e9:>11,.2f} {one.ops:>9,} {one.syncs:>6}"
        f" {one.seconds:>12.4f}"
    )
    print(
        f"{'plan: + each horizon step':<34} {per_step.flops / 1e9:>11,.2f} {per_step.ops:>9,}"
        f" {'':>6} {per_step.seconds:>12.4f}"
    )
    print(
        f"{f'encode {chunk} frames':<34} {encode_unit.flops / 1e9:>11,.1f} {encode_unit.ops:>9,}"
        f" {encode_unit.syncs:>6} {encode_unit.seconds:>12.3f} {encode_count:>10,}"
    )

    train_flops = sum(u.flops * n for u, n in units.values())
    train_ops = sum(u.ops * n for u, n in units.values())
    train_here = sum(u.seconds * n for u, n in units.values())
    here_rows, gpu_rows = planner.chunk_rows, default_chunk_size("cuda")
    plan_flops, _, plan_here = plan_cost(here_rows)
    _, plan_launches_gpu, _ = plan_cost(gpu_rows)
    eval_flops = plan_flops + encode_count * encode_unit.flops
    eval_launches = plan_launches_gpu + encode_count * encode_unit.ops
    eval_here = plan_here + encode_count * encode_unit.seconds
    peak, launch = args.peak_tflops, args.launch_us
    train_floor = floor(train_flops, train_ops, peak, launch)
    eval_floor = floor(eval_flops, eval_launches, peak, launch)
    print(
        f"\none run      {'PFLOP':>8} {'launches':>12} {'this machine (projected)':>26}"
        f" {f'GPU floor ({peak:.0f} TFLOP/s, {launch:g} us)':>34}"
    )
    for name, flops, ops, here, low in (
        ("train", train_flops, train_ops, train_here, train_floor),
        ("eval", eval_flops, eval_launches, eval_here, eval_floor),
        (
            "total",
            train_flops + eval_flops,
            train_ops + eval_launches,
            train_here + eval_here,
            train_floor + eval_floor,
        ),
    ):
        print(f"{name:<11} {flops / 1e15:>8,.2f} {ops:>12,.0f} {hours(here):>26} {hours(low):>34}")
    print(
        f"Table 2's {args.runs} Wall runs, one at a time: this machine {hours(args.runs * (train_here + eval_here))},"
        f" GPU floor {hours(args.runs * (train_floor + eval_floor))}"
    )
    print(
        f"(GPU launches with {gpu_rows}-row planning chunks, {max(1, gpu_rows // k)} problems each;"
        f" this machine's with {here_rows}-row chunks, {max(1, here_rows // k)} problems each)"
    )


if __name__ == "__main__":
    main()
