"""Generate a task's offline dataset and write it to disk, or verify one (the
``python -m torchrl_jepa.data`` CLI: ``generate`` and ``verify``)."""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from torchrl_jepa.data.dataset import OfflineDataset, load_dataset
from torchrl_jepa.data.format import DatasetError
from torchrl_jepa.data.writing import (
    check_replaceable,
    check_writable,
    remove_stale_writes,
    save_dataset,
)
from torchrl_jepa.interrupt import Interrupted, exit_interrupted, handle_signals
from torchrl_jepa.tasks import TASKS, Task, get_task
from torchrl_jepa.validation import MAX_SEED, check_range


def generate_dataset(
    task: str | Task,
    out: str | os.PathLike,
    num_trajectories: int = 1000,
    seed: int = 0,
    length: int | None = None,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 2,
    layout: str | None = None,
) -> OfflineDataset:
    """Generate ``task``'s dataset, write it atomically to ``out`` and load it back.

    Args:
        task: a :class:`~torchrl_jepa.tasks.Task` or its name (``"ws"``, ``"wb"``, ``"maze"``).
        length: actions per trajectory (None: the task's, 64 Wall, 100 Maze).
        workers: rendering processes of the Maze generator.
        layout: Wall layout mode, ``"fixed"`` (default) or ``"random"``.
    """
    check_range("seed", seed, 0, MAX_SEED)
    for name, value in (("num_trajectories", num_trajectories), ("length", length)):
        check_range(name, value, 1)
    check_range("workers", workers, 0)
    task = get_task(task, layout=layout)
    out = Path(out)
    if out.exists() and not overwrite:
        raise FileExistsError(f"{out} already exists (use --overwrite to replace it)")
    check_replaceable(out)  # before minutes of generation
    check_writable(out, task.dataset_bytes(num_trajectories, length or task.data_length))
    removed = remove_stale_writes(out)
    start = time.perf_counter()
    data, meta = task.generate(num_trajectories, seed, length, progress=progress, workers=workers)
    save_dataset(data, meta, out, overwrite=overwrite)
    dataset = load_dataset(out)
    dataset.generation_seconds = time.perf_counter() - start
    dataset.removed_leftovers = removed
    return dataset


def _dir_size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file())


def main(argv: list[str] | None = None) -> None:
    """The CLI; SIGINT/SIGTERM end it with one line and exit code 130/143 (nothing of an
    unfinished dataset is kept: re-running generates it)."""
    try:
        with handle_signals():
            _main(argv)
    except Interrupted as err:
        exit_interrupted(err)


def _main(argv: list[str] | None) -> None:
    parser = argparse.ArgumentParser(prog="python -m torchrl_jepa.data", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    gen = sub.add_parser("generate", help="generate an offline dataset")
    gen.add_argument("--task", "--preset", dest="task", required=True, choices=sorted(TASKS))
    modes = dict.fromkeys(m for name in sorted(TASKS) for m in get_task(name).layout_modes)
    gen.add_argument(
        "--layout", choices=list(modes), default=None, help="Wall layout mode (default fixed)"
    )
    gen.add_argument("--num-trajectories", type=int, default=1000)
    gen.add_argument(
        "--length", type=int, default=None, help="actions per trajectory (64 Wall, 100 Maze)"
    )
    gen.add_argument("--workers", type=int, default=2, help="Maze rendering processes")
    gen.add_argument("--seed", type=int, default=0)
    gen.add_argument("--out", required=True, type=Path)
    gen.add_argument("--overwrite", action="store_true")
    gen.add_argument("--no-progress", action="store_true")
    ver = sub.add_parser("verify", help="check every byte of a dataset against its meta.json")
    ver.add_argument("path", type=Path)
    args = parser.parse_args(argv)
    if args.command == "generate":
        if not 0 <= args.seed <= MAX_SEED:
            parser.error(f"--seed must lie in [0, {MAX_SEED}], got {args.seed}")
        for flag, value, low in (("--num-trajectories", args.num_trajectories, 1),
                                 ("--length", args.length, 1), ("--workers", args.workers, 0)):  # fmt: skip
            if value is not None and value < low:
                parser.error(f"{flag} must be >= {low}, got {value}")
    if args.command == "verify":
        _verify(args.path)
        return

    try:
        ds = generate_dataset(
            args.task,
            args.out,
            num_trajectories=args.num_trajectories,
            seed=args.seed,
            length=args.length,
            overwrite=args.overwrite,
            progress=not args.no_progress,
            workers=args.workers,
            layout=args.layout,
        )
    except (ValueError, OSError) as err:
        parser.error(str(err))
    m = ds.meta
    seconds = ds.generation_seconds
    print(
        f"{m['preset']} dataset"
        + (f" ({m['layout_mode']} layout)" if m.get("layout_mode") else "")
        + f" written to {ds.path}\n"
        f"  trajectories      {m['num_trajectories']} x {m['frames_per_trajectory']} frames = {m['num_frames']} frames\n"
        + get_task(args.task, layout=args.layout).describe_dataset(m)
        + f"  size on disk      {_dir_size(ds.path) / 2**20:.1f} MiB\n"
        f"  time              {seconds:.1f} s ({m['num_frames'] / seconds:,.0f} frames/s end to end)"
        + "".join(f"\n  removed leftover  {p} (an interrupted write)" for p in ds.removed_leftovers)
    )


def _verify(path: Path) -> None:
    start = time.perf_counter()
    try:
        ds = load_dataset(path, verify="full")
    except DatasetError as err:
        print(f"FAILED: {err}", file=sys.stderr)
        raise SystemExit(1) from None
    arrays = ds.meta["arrays"]
    print(
        f"OK: {path}: {len(arrays)} arrays, {sum(a['bytes'] for a in arrays.values()) / 2**20:.1f}"
        f" MiB, every byte matches meta.json ({time.perf_counter() - start:.1f} s)"
    )


if __name__ == "__main__":
    main()
