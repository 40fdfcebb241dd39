"""The trainer's two cost savers side by side, on real Wall windows (64 x 17 frames).

    python benchmarks/bench_trainer_phases.py [--encoder big] [--steps 6] [--trajectories 300]
        [--bf16 auto|true|false] [--device cuda]

1. Encoder phase of VF_quasi: the value loss with an EMA target encoder (``value_target_tau``
   < 1: a second encoder pass per step) against the stop-gradient target of tau = 1 (the
   default: the online latents detached), and the latter with ``TrainConfig(compile=True)``
   (its one-off compile time is reported).
2. Sep predictor phase: encoding every window's frames with the frozen encoder at each step
   against sampling windows of latents encoded once (``WindowSampler``); the one-off encoding
   is reported and amortised over ``--phase-steps`` (1000 at scale=cpu).

Median seconds per step (each step ends in ``.item()``, which waits for CUDA work); ratios are
measured in the same process; ``--device cuda`` runs it on a GPU. ``--bf16 auto`` (the default)
is the recipe's choice for the device: bf16 autocast where it is fast, fp32 on AVX2-only CPUs.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from torchrl_jepa.device import configure_device, describe_device, resolve_bf16, resolve_device
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.models import Predictor, make_distance
from torchrl_jepa.models.encoders import make_encoder
from torchrl_jepa.training import TrainConfig, WindowSampler, WorldModelTrainer


def make_trainer(
    encoder_size: str,
    value_target_tau: float,
    device: torch.device,
    bf16: bool,
    compile_: bool = False,
) -> WorldModelTrainer:
    torch.manual_seed(0)
    encoder = make_encoder(encoder_size, in_channels=2).to(device)
    predictor = Predictor(latent_dim=encoder.latent_dim, action_dim=2).to(device)
    distance = make_distance("iqe", encoder.latent_dim).to(device)
    cfg = TrainConfig(
        steps=10_000,
        bf16=bf16,
        compile=compile_,
        loss={"value": {"num_random_goals": 4, "target_tau": value_target_tau}},
    )
    return WorldModelTrainer("VF_quasi", encoder, predictor, distance, cfg)


def step_time(trainer: WorldModelTrainer, sample, steps: int) -> float:
    times = []
    for _ in range(steps + 1):  # the first step warms up
        batch = sample()
        t = time.perf_counter()
        trainer.train_step(batch)
        times.append(time.perf_counter() - t)
    return sorted(times[1:])[steps // 2]


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--encoder", default="big", choices=("small", "big"))
    ap.add_argument("--steps", type=int, default=6)
    ap.add_argument("--trajectories", type=int, default=300)
    ap.add_argument("--phase-steps", type=int, default=1000)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", help="cpu, cuda, cuda:N or auto")
    ap.add_argument("--bf16", default="auto", choices=("auto", "true", "false"))
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    device = resolve_device(args.device)
    configure_device(device)
    bf16 = resolve_bf16(args.bf16 if args.bf16 == "auto" else args.bf16 == "true", device)
    with tempfile.TemporaryDirectory() as tmp:
        data = generate_dataset(
            "wb", Path(tmp) / "wb", num_trajectories=args.trajectories, progress=False
        )
        gen = torch.Generator().manual_seed(0)
        frames = data.replay_buffer(64, 17, generator=gen).sample

        ema = step_time(make_trainer(args.encoder, 0.5, device, bf16), frames, args.steps)
        stop = step_time(make_trainer(args.encoder, 1.0, device, bf16), frames, args.steps)
        compiled = make_trainer(args.encoder, 1.0, device, bf16, compile_=True)
        t = time.perf_counter()
        compiled.train_step(frames())  # compiles
        compile_seconds = time.perf_counter() - t
        compiled_step = step_time(compiled, frames, args.steps)

        trainer = make_trainer(args.encoder, 1.0, device, bf16)
        trainer.phase_index, trainer.step_in_phase = 1, 0  # straight to the predictor phase
        trainer._start_phase()
        on_frames = step_time(trainer, frames, args.steps)
        t = time.perf_counter()
        sampler = WindowSampler(trainer, data, 64, 17, generator=gen, bf16=bf16, progress=False)
        sampler()  # encodes the dataset once
        encode = time.perf_counter() - t
        on_latents = step_time(trainer, sampler, args.steps)
    num_frames = data.data.batch_size[0]
    precision = "bf16 autocast" if bf16 else "fp32"
    print(
        f"VF_quasi, {args.encoder} encoder, 64 x 17 frames, {precision}, on {describe_device(device)}"
    )
    print(
        f"encoder phase   EMA target encoder {ema:.3f} s/step   stop-gradient {stop:.3f} s/step"
        f"   {ema / stop:.2f}x"
    )
    print(
        f"                compiled {compiled_step:.3f} s/step   {stop / compiled_step:.2f}x vs eager"
        f" (compile + first step {compile_seconds:.0f} s)"
    )
    amortised = on_latents + encode / args.phase_steps
    print(
        f"predictor phase frames {on_frames:.3f} s/step   latents {on_latents:.4f} s/step"
        f"   {on_frames / on_latents:.1f}x per step"
    )
    print(
        f"                encoding {num_frames} frames once: {encode:.1f} s;"
        f" over {args.phase_steps} steps {amortised:.4f} s/step, {on_frames / amortised:.1f}x"
    )


if __name__ == "__main__":
    main()
