"""two_level's map phase (h regressed from E_1's latents onto E_2's, both encoders frozen) on
frame windows against windows of both encoders' latents encoded once, side by side.

    OMP_NUM_THREADS=1 python benchmarks/bench_two_level_map.py [--steps 3] [--trajectories 20]

The recipe's models at scale=default / table (the ``small`` encoder twice, latent_dim 512, h an
MLP of 1024 hidden units), WB-sized frames 2 x 64 x 64 (random: a conv encoder's cost does not
depend on what the frames show), 64 x 17 windows, fp32. Before: each step encodes the
window's frames with both encoders (what the map phase did). After: the
:class:`~torchrl_jepa.training.WindowSampler` encodes the dataset once with both encoders and
samples windows of ``latent`` / ``planning_latent``. Median CPU seconds of the process per step
(sampling included; with one thread, the cost on one core even when other jobs share the
cores; wall seconds beside them); the one-off encoding is reported per frame and projected onto
the table's dataset (1000 trajectories of 65 frames) amortised over its P = 3000 map steps.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from tensordict import TensorDict
from torch import nn

from torchrl_jepa.data import OfflineDataset
from torchrl_jepa.models import EuclideanDistance, Predictor
from torchrl_jepa.models.encoders import make_encoder
from torchrl_jepa.training import TrainConfig, WindowSampler, WorldModelTrainer

FRAMES = 65  # frames per trajectory (data.length 64)
TABLE_FRAMES, TABLE_STEPS = 1000 * FRAMES, 3000


def synthetic_wb(trajectories: int) -> OfflineDataset:
    n = trajectories * FRAMES
    g = torch.Generator().manual_seed(0)
    step = torch.arange(FRAMES).repeat(trajectories)
    data = TensorDict(
        {
            "pixels": torch.randint(0, 256, (n, 2, 64, 64), dtype=torch.uint8, generator=g),
            "action": torch.rand(n, 2, generator=g) * 2 - 1,
            "episode": torch.arange(trajectories).repeat_interleave(FRAMES),
            "step": step,
            ("next", "done"): (step == FRAMES - 1)[:, None],
        },
        batch_size=[n],
    )
    meta = {"num_trajectories": trajectories, "frames_per_trajectory": FRAMES, "task": "wb"}
    return OfflineDataset(data, meta)


def map_phase_trainer() -> WorldModelTrainer:
    torch.manual_seed(0)
    e1, e2 = make_encoder("small", 2, 0, 512), make_encoder("small", 2, 0, 512)
    h = nn.Sequential(nn.Linear(512, 1024), nn.GELU(), nn.Linear(1024, 512))
    cfg = TrainConfig(steps=300, predictor_steps=TABLE_STEPS, batch_size=64)
    trainer = WorldModelTrainer("two_level", e1, Predictor(512, 2), EuclideanDistance(), cfg,
                                planning_encoder=e2, latent_map=h)  # fmt: skip
    trainer.phase_index = len(trainer.phases) - 1  # straight to the map phase
    trainer._start_phase()
    assert trainer.phase.name == "map"
    return trainer


def step_time(trainer: WorldModelTrainer, sample, steps: int) -> tuple[float, float]:
    """Median (CPU, wall) seconds of a step, sampling included."""
    cpu, wall = [], []
    for _ in range(steps + 1):  # the first step warms up
        tic, tac = time.process_time(), time.perf_counter()
        trainer.train_step(sample())
        cpu.append(time.process_time() - tic)
        wall.append(time.perf_counter() - tac)
    return statistics.median(cpu[1:]), statistics.median(wall[1:])


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--trajectories", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    data = synthetic_wb(args.trajectories)
    trainer = map_phase_trainer()
    frames = data.replay_buffer(64, 17, generator=torch.Generator().manual_seed(0)).sample
    before, before_wall = step_time(trainer, frames, args.steps)
    sampler = WindowSampler(trainer, data, 64, 17, torch.Generator().manual_seed(0),
                            progress=False)  # fmt: skip
    tic = time.process_time()
    batch = sampler()  # encodes the dataset once, with both encoders
    encode = time.process_time() - tic
    assert "pixels" not in batch.keys() and "planning_latent" in batch.keys()
    after, after_wall = step_time(trainer, sampler, args.steps)
    num_frames = data.data.batch_size[0]
    per_frame = encode / num_frames
    amortised = after + per_frame * TABLE_FRAMES / TABLE_STEPS
    print(
        f"two_level map phase, small encoders, 64 x 17 windows, fp32, {args.threads} thread(s);"
        " CPU seconds of this process (wall in brackets: inflated when the cores are shared)"
    )
    print(f"before (frames, both encoders per step)  {before:.3f} s/step  [{before_wall:.3f}]")
    print(
        f"after  (cached latents)                  {after:.4f} s/step [{after_wall:.4f}]"
        f"   {before / after:.0f}x"
    )
    print(
        f"one-off encoding: {encode:.1f} s for {num_frames} frames"
        f" ({per_frame * 1e3:.2f} ms/frame, both encoders); table ({TABLE_FRAMES} frames,"
        f" {TABLE_STEPS} steps): {per_frame * TABLE_FRAMES:.0f} s once,"
        f" {amortised:.4f} s/step amortised, {before / amortised:.1f}x"
    )
    print(
        f"table map phase: {before * TABLE_STEPS / 60:.0f} min before,"
        f" {amortised * TABLE_STEPS / 60:.1f} min after (encoding included)"
    )


if __name__ == "__main__":
    main()
