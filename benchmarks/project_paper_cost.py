"""Project the wall-clock of full ``scale=paper`` runs from a short measured one.

    python recipes/offline_vf_jepa.py scale=paper device=cuda train.steps=300 \\
        train.predictor_steps=300 eval.episodes=20 logger=csv run_dir=outputs/paper-probe
    python benchmarks/project_paper_cost.py outputs/paper-probe

Training seconds scale with the steps of the run against ``--paper-steps`` per phase (7500 at
scale=paper), except the one-off encoding of the dataset for a frozen-encoder phase
(``seconds.train_encode_latents``, taken once); evaluation seconds scale with its episodes against
``--paper-episodes`` (200 Wall); the rest is taken as measured. Table 2 is ``--runs`` such runs (10 approaches x 3 tasks x 3 seeds =
90; Maze runs differ, so this is an estimate for the Wall columns).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def project(metrics: dict, paper_steps: int, paper_episodes: int) -> dict[str, float]:
    """Seconds of one paper-scale run: ``train``, ``eval``, ``other`` and ``total``."""
    seconds = metrics["seconds"]
    phases = 2 if metrics["budget"]["train_steps"] > metrics["config"]["train"]["steps"] else 1
    steps = metrics["budget"]["train_steps"]
    once = seconds.get("train_encode_latents", 0.0)
    train = (seconds["train"] - once) * paper_steps * phases / steps + once
    evaluation = seconds["eval"] * paper_episodes / metrics["mpc"]["episodes"]
    other = sum(v for k, v in seconds.items() if k not in ("train", "eval", "train_encode_latents"))
    return {"train": train, "eval": evaluation, "other": other, "total": train + evaluation + other}


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("run_dir", type=Path)
    ap.add_argument("--paper-steps", type=int, default=7500, help="steps per phase")
    ap.add_argument("--paper-episodes", type=int, default=200)
    ap.add_argument("--runs", type=int, default=90, help="runs of Table 2")
    args = ap.parse_args()
    metrics = json.loads((args.run_dir / "metrics.json").read_text())
    seconds, budget = metrics["seconds"], metrics["budget"]
    print(
        f"measured: {metrics['approach']} on {metrics['task']}, device {metrics['config'].get('device')},"
        f" {budget['train_steps']} steps in {seconds['train']:.0f} s,"
        f" {metrics['mpc']['episodes']} episodes ({budget['planner']}) in {seconds['eval']:.0f} s"
    )
    p = project(metrics, args.paper_steps, args.paper_episodes)
    print(
        f"one scale=paper run: train {p['train'] / 60:.1f} min + eval {p['eval'] / 60:.1f} min"
        f" + other {p['other'] / 60:.1f} min = {p['total'] / 3600:.2f} h"
    )
    print(f"Table 2 ({args.runs} runs, one at a time): {p['total'] * args.runs / 3600:.1f} h")


if __name__ == "__main__":
    main()
