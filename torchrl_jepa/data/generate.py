"""Generate a dataset preset and write it to disk (the ``python -m torchrl_jepa.data`` CLI)."""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from torchrl_jepa.data.collect import generate_wall_trajectories
from torchrl_jepa.data.dataset import OfflineDataset, load_dataset, save_dataset
from torchrl_jepa.envs import wall

PRESETS = ("ws", "wb")


def generate_dataset(
    preset: str,
    out: str | os.PathLike,
    num_trajectories: int = 1000,
    seed: int = 0,
    length: int = 64,
    overwrite: bool = False,
    progress: bool = True,
) -> OfflineDataset:
    """Generate the ``preset`` dataset, write it atomically to ``out`` and load it back."""
    if preset not in PRESETS:
        raise ValueError(f"unknown dataset preset {preset!r}; valid presets: {list(PRESETS)}")
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists (use --overwrite to replace it)")
    start = time.perf_counter()
    data, stats = generate_wall_trajectories(
        preset, num_trajectories, seed, length, progress=progress
    )
    p = wall.get_preset(preset)
    meta = {
        "task": "wall",
        "preset": preset,
        "seed": seed,
        **stats,
        "action_max_norm": p.max_norm,
        "action_dim": 2,
        "pixel_shape": list(data["pixels"].shape[1:]),
        "generator": "heading random walk, von Mises kappa=5, door-anchored crossing half",
    }
    save_dataset(data, meta, out, overwrite=overwrite)
    dataset = load_dataset(out)
    dataset.generation_seconds = time.perf_counter() - start
    return dataset


def _dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchrl_jepa.data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="generate an offline dataset")
    gen.add_argument("--preset", required=True, choices=PRESETS)
    gen.add_argument("--num-trajectories", type=int, default=1000)
    gen.add_argument("--length", type=int, default=64, help="actions per trajectory")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--out", required=True, type=Path)
    gen.add_argument("--overwrite", action="store_true")
    gen.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)

    try:
        ds = generate_dataset(
            args.preset,
            args.out,
            num_trajectories=args.num_trajectories,
            seed=args.seed,
            length=args.length,
            overwrite=args.overwrite,
            progress=not args.no_progress,
        )
    except (ValueError, FileExistsError) as err:
        parser.error(str(err))
    m = ds.meta
    seconds = ds.generation_seconds
    print(
        f"{m['preset']} dataset written to {ds.path}\n"
        f"  trajectories      {m['num_trajectories']} x {m['frames_per_trajectory']} frames = {m['num_frames']} frames\n"
        f"  crossing the wall {m['crossing_count']} ({m['crossing_fraction']:.1%})\n"
        f"  action norm       mean {m['action_norm_mean']:.3f}, std {m['action_norm_std']:.3f}, max {m['action_max_norm']}\n"
        f"  size on disk      {_dir_size(ds.path) / 2**20:.1f} MiB\n"
        f"  time              {seconds:.1f} s ({m['num_frames'] / seconds:,.0f} frames/s end to end)"
    )


if __name__ == "__main__":
    main()
