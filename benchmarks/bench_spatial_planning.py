"""The spatial world model's cost against the flat one, measured side by side in one run.

Every model is built by the recipe's own builders (``make_models``, ``make_planner``) from the
``scale=table`` config of ``task`` / ``approach`` with ``model.kind=flat`` (the paper's: small
conv encoder into 512-d, MLP predictor 1.3M parameters) or ``model.kind=spatial`` with
``model.map_size`` 16 (16 x 16 x 16 = 4096-d map) and 8 (16 x 8 x 8 = 1024-d), and on the 8 x 8
map the wider or deeper conv predictors of issue #38 (``--models spatial8 spatial8-c64
spatial8-l5 spatial8-c64-l4``: hidden channels 64, five or four convolutions), and the 64-channel
one with the layout's 16 fixed channels on the map (``spatial8-c64-lg4``:
``model.spatial_layout_grid=4``, the map 32 x 8 x 8). Two costs:

* ``replan``: one ``MPPIPlanner.plan`` call of the table's planner (K = 200 samples, H = 32,
  1 iteration; ``planner.bf16=false`` as at ``scale=table``) for E problems at once, with the
  approach's planning distance (the VF family: on the head over the map for the spatial model);
* ``train step``: encoder forward over a ``[64, 17]`` window of frames, a 16-step open-loop
  predictor rollout from the first latent, an MSE against the (detached) encoded frames, and
  the backward pass (fp32): the cost of one joint JEPA step without the encoder losses.

Timings are medians over ``--reps``, the models interleaved in every repetition.
``--memory-format`` adds, for every spatial model, a copy whose conv predictor runs on
contiguous (NCHW) maps instead of channels-last ones (``SpatialPredictor(channels_last=False)``,
the layout before it was the default) and prints each pair's ratio.

Usage:
    OMP_NUM_THREADS=1 python benchmarks/bench_spatial_planning.py
    python benchmarks/bench_spatial_planning.py --threads 2 --problems 1 10 --approach VF_quasi
    OMP_NUM_THREADS=1 python benchmarks/bench_spatial_planning.py --models spatial8 \
        spatial8-c64 --memory-format
"""

from __future__ import annotations

import argparse
import copy
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import load_config, make_models, make_planner
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.models import count_parameters

CONFIG_DIR = Path(__file__).resolve().parents[1] / "recipes" / "config"

#: label -> the ``model.*`` overrides of that model
MODELS = {
    "flat": ["model.kind=flat"],
    "spatial16": ["model.kind=spatial", "model.map_size=16"],
    "spatial8": ["model.kind=spatial", "model.map_size=8"],
    "spatial8-c64": [
        "model.kind=spatial",
        "model.map_size=8",
        "model.spatial_predictor_channels=64",
    ],
    "spatial8-l5": ["model.kind=spatial", "model.map_size=8", "model.spatial_predictor_layers=5"],
    "spatial8-c64-l4": [
        "model.kind=spatial",
        "model.map_size=8",
        "model.spatial_predictor_channels=64",
        "model.spatial_predictor_layers=4",
    ],
    "spatial8-c64-lg4": [
        "model.kind=spatial",
        "model.map_size=8",
        "model.spatial_predictor_channels=64",
        "model.spatial_layout_grid=4",
    ],
}
DEFAULT_MODELS = ("flat", "spatial16", "spatial8")


def build(task: str, approach: str, overrides: list[str]):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(
            config_name="offline_vf_jepa",
            overrides=[f"task={task}", f"approach={approach}", "scale=table", "device=cpu"]
            + list(overrides),
        )
    run = load_config(cfg)
    return run, make_models(run)


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def median_seconds(jobs: dict, reps: int, warmup: int) -> dict[str, float]:
    """Median wall time of each job, the jobs interleaved within every repetition."""
    for _ in range(warmup):
        for fn in jobs.values():
            fn()
    times: dict[str, list[float]] = {k: [] for k in jobs}
    for _ in range(reps):
        for key, fn in jobs.items():
            t0 = time.perf_counter()
            fn()
            times[key].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in times.items()}


def with_nchw_copies(built: dict) -> dict:
    """Every spatial model followed by a copy whose predictor runs on NCHW maps (``/nchw``)."""
    out = {}
    for name, (run, models) in built.items():
        out[name] = (run, models)
        if hasattr(models.predictor, "channels_last"):
            nchw = copy.deepcopy(models)
            nchw.predictor.channels_last = False
            out[f"{name}/nchw"] = (run, nchw)
    return out


def print_layout_ratios(secs: dict[str, float]) -> None:
    """``name/nchw`` over ``name``: how much faster the channels-last predictor is."""
    pairs = [(n, f"{n}/nchw") for n in secs if f"{n}/nchw" in secs]
    if pairs:
        cells = [f"{n} {secs[m] / secs[n]:.2f}x" for n, m in pairs]
        print("    channels-last speed-up (NCHW time / channels-last time): " + "   ".join(cells))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", default="wb")
    parser.add_argument("--approach", default="VF", help="VF: Euclidean on the map's head")
    parser.add_argument("--models", nargs="+", default=list(DEFAULT_MODELS), choices=list(MODELS))
    parser.add_argument("--problems", type=int, nargs="+", default=[1], help="E per replan")
    parser.add_argument("--reps", type=int, default=5)
    parser.add_argument("--warmup", type=int, default=1)
    parser.add_argument("--threads", type=int, default=None, help="default: torch's")
    parser.add_argument("--batch", type=int, default=64, help="windows per training step")
    parser.add_argument("--frames", type=int, default=17, help="frames per window")
    parser.add_argument("--train-reps", type=int, default=3)
    parser.add_argument("--no-train", action="store_true", help="time the replans only")
    parser.add_argument(
        "--memory-format", action="store_true", help="time each spatial predictor on NCHW too"
    )
    args = parser.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)

    built = {name: build(args.task, args.approach, MODELS[name]) for name in args.models}
    if args.memory_format:
        built = with_nchw_copies(built)
    run0 = next(iter(built.values()))[0]
    print(
        f"CPU {cpu_name()}; threads {torch.get_num_threads()}; torch {torch.__version__};"
        f" task {args.task}, approach {args.approach}, planner {run0.planner.preset}"
        f" (scale=table, bf16 {run0.planner.bf16})"
    )
    for name, (run, models) in built.items():
        dist = models.planning_distance
        print(
            f"  {name:<10} D = {run.model.latent_size:>5}; encoder"
            f" {count_parameters(models.encoder):>9,} predictor"
            f" {count_parameters(models.predictor):>9,} planning distance"
            f" {type(dist).__name__} ({count_parameters(dist):,} params)"
        )

    # ------------------------------------------------------------------ one MPPI replan
    gen = torch.Generator().manual_seed(0)
    first = "flat" if "flat" in built else next(iter(built))
    print(f"\nms per MPPI replan (one plan() call for E problems; median), ratio to {first}")
    for e in args.problems:
        jobs = {}
        for name, (run, models) in built.items():
            planner = make_planner(run, models.predictor, models.planning_distance, seed=0)
            d = run.model.latent_size
            z, goal = torch.randn(e, d, generator=gen), torch.randn(e, d, generator=gen)

            def replan(planner=planner, z=z, goal=goal):
                with torch.no_grad():
                    planner.plan(z, goal)

            jobs[name] = replan
        k, h, i = planner.config.num_samples, planner.config.horizon, planner.config.iterations
        secs = median_seconds(jobs, args.reps, args.warmup)
        base = secs.get("flat") or next(iter(secs.values()))
        cells = [
            f"{n} {1e3 * s:8.1f} ms" + (f" ({s / base:5.2f}x)" if base else "")
            for n, s in secs.items()
        ]
        print(f"  E={e:<4} K={k} H={h} I={i}:  " + "   ".join(cells), flush=True)
        print_layout_ratios(secs)

    if args.no_train:
        return
    # ------------------------------------------------------------------ one training step
    b, t = args.batch, args.frames
    print(
        f"\ns per training step (encoder fwd over [{b}, {t}] frames, {t - 1}-step rollout,"
        f" MSE, backward; fp32; median), ratio to {first}"
    )
    jobs = {}
    for name, (run, models) in built.items():
        task = run.task
        pixels = torch.randint(0, 256, (b, t, task.in_channels, 64, 64), dtype=torch.uint8)
        proprio = (torch.randn(b, t, task.proprio_dim),) if task.proprio_dim else ()
        actions = torch.randn(b, t - 1, task.action_dim)
        enc, pred = models.encoder.train(), models.predictor.train()

        def step(enc=enc, pred=pred, pixels=pixels, proprio=proprio, actions=actions):
            enc.zero_grad(set_to_none=True)
            pred.zero_grad(set_to_none=True)
            z = enc(pixels, *proprio)
            loss = F.mse_loss(pred.rollout(z[:, 0], actions), z[:, 1:].detach())
            loss.backward()

        jobs[name] = step
    secs = median_seconds(jobs, args.train_reps, 1)
    base = secs.get("flat") or next(iter(secs.values()))
    cells = [f"{n} {s:6.2f} s" + (f" ({s / base:5.2f}x)" if base else "") for n, s in secs.items()]
    print("  " + "   ".join(cells))
    print_layout_ratios(secs)


if __name__ == "__main__":
    sys.exit(main())
