"""Streamed Wall data (``data.source=stream``): generation speed, and what a refresh schedule
adds to a training step of the table budget, side by side.

    python benchmarks/bench_stream.py [--refresh 100] [--every 50] [--steps 4] [--threads 1]

Measures, on ``--threads`` threads (1: one core, the generation's own cost):

* trajectories per second of :class:`~torchrl_jepa.data.TrajectoryStream` chunk generation
  (``--refresh`` WB trajectories of the task's length per chunk, layout=validation);
* a training step of ``scale=table`` (its encoder, batch 64 x 17 frames, approach VF_quasi):
  an encoder-phase step on frames, and a predictor-phase step on cached latents, whose
  refreshes also encode the new chunk with the frozen encoder;
* the per-step overhead of the schedule (one chunk every ``--every`` steps) and its ratio to
  each step.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from hydra import compose, initialize_config_dir

from torchrl_jepa.device import describe_device
from torchrl_jepa.experiment import load_config, make_models, make_trainer
from torchrl_jepa.experiment.build import make_stream
from torchrl_jepa.experiment.resolvers import register_config_resolvers

CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "recipes" / "config")


def _timed(fn, reps: int) -> float:
    """Median seconds of ``fn()`` over ``reps`` calls (after one warm-up call)."""
    fn()
    times = []
    for _ in range(reps):
        tic = time.perf_counter()
        fn()
        times.append(time.perf_counter() - tic)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--refresh", type=int, default=100, help="trajectories per refresh")
    ap.add_argument("--every", type=int, default=50, help="training steps between refreshes")
    ap.add_argument("--steps", type=int, default=4, help="timed training steps per phase")
    ap.add_argument("--chunks", type=int, default=3, help="timed chunk generations")
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    register_config_resolvers()
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose(
            config_name="offline_vf_jepa",
            overrides=[
                "task=wb",
                "task.layout=validation",
                "approach=VF_quasi",
                "scale=table",
                "data.source=stream",
                f"data.stream_capacity={args.refresh}",
                f"data.stream_refresh={args.refresh}",
                "data.stream_refresh_every=0",
                "device=cpu",
            ],
        )
    run = load_config(cfg)

    # ---- generation: one chunk of --refresh trajectories
    stream = make_stream(run)
    chunk = iter(range(10**9))
    gen_s = _timed(lambda: stream._write(0, next(chunk)), args.chunks)
    per_s = args.refresh / gen_s

    # ---- training steps of the table budget: encoder phase (frames), predictor phase (latents)
    torch.manual_seed(0)
    trainer = make_trainer(run, make_models(run))
    t = run.train
    frames = stream.replay_buffer(t.batch_size, t.slice_len, generator=torch.Generator())
    encoder_step = _timed(lambda: trainer.train_step(frames.sample()), args.steps)
    predictor = trainer.phases[-1]
    latents = stream.encode_latents(predictor.encoder)
    tic = time.perf_counter()
    latents.chunk_ids = [-1]  # re-encode the chunk, as a refresh does
    latents.advance(0)
    encode_s = time.perf_counter() - tic
    trainer.phase_index, trainer.step_in_phase = len(trainer.phases) - 1, 0  # skip to it
    trainer._start_phase()
    lat_rb = latents.replay_buffer(t.batch_size, t.slice_len, generator=torch.Generator())
    predictor_step = _timed(lambda: trainer.train_step(lat_rb.sample()), args.steps)

    overhead_enc = gen_s / args.every
    overhead_pred = (gen_s + encode_s) / args.every
    print(f"device: {describe_device(run.device)}; threads {args.threads}")
    print(
        f"generation: {args.refresh} WB trajectories x {stream.frames_per_trajectory} frames in"
        f" {gen_s:.3f} s = {per_s:.0f} trajectories/s ({per_s * 3600 / 1e6:.2f} M/hour);"
        f" encoding them (frozen {run.model.encoder} encoder): {encode_s:.3f} s"
    )
    print(
        f"training step, scale=table, batch {t.batch_size}x{t.slice_len}: encoder phase"
        f" {encoder_step:.3f} s, predictor phase (latents) {predictor_step:.4f} s"
    )
    print(
        f"refresh {args.refresh} every {args.every} steps: +{overhead_enc * 1e3:.1f} ms/step"
        f" = {overhead_enc / encoder_step:.2%} of an encoder-phase step;"
        f" +{overhead_pred * 1e3:.1f} ms/step (with encoding)"
        f" = {overhead_pred / predictor_step:.2%} of a predictor-phase step"
    )


if __name__ == "__main__":
    main()
