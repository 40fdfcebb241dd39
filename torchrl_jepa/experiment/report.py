"""What a run measures and reports: MPC evaluation, value quality, latent probes, the random
floor, curve points, plots, ``metrics.json`` and the printed summary."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import torch

from torchrl_jepa.data.storage import gather
from torchrl_jepa.experiment.build import make_encode, make_planner
from torchrl_jepa.experiment.config import RunConfig
from torchrl_jepa.metrics import linear_probe_r2
from torchrl_jepa.planners.mpc import MPCResult, evaluate
from torchrl_jepa.tasks import get_task
from torchrl_jepa.training import WorldModelTrainer


def run_mpc(run: RunConfig, encode, planner, episodes: int, progress: bool = True) -> MPCResult:
    """Closed-loop MPC on the task's fixed evaluation problems."""
    e = run.eval
    return evaluate(
        run.task,
        encode,
        planner,
        episodes=episodes,
        seed=e.seed,
        replan_every=e.replan_every,
        chunk=e.chunk,
        progress=progress,
        device=run.device,
    )


def value_quality(run: RunConfig, encode, distance) -> dict:
    """Correlation of -V(s, g) with the true shortest-path distance ({} without ground truth)."""
    return run.task.value_quality(encode, distance, run.eval.value_pairs, run.eval.seed + 1)


@torch.no_grad()
def latent_probe(run: RunConfig, encode, dataset) -> dict:
    """What the latents carry linearly: held-out R² of ridge probes from ``eval.probe_frames``
    random training frames' latents to the task's probe targets (the agent position; the Wall
    layout where it varies), each the mean over its coordinates."""
    total = dataset.data.batch_size[0]
    n = min(run.eval.probe_frames, total)
    if n < 6:
        return {}
    g = torch.Generator().manual_seed(run.eval.seed + 2)
    frames = gather(dataset.data, torch.randperm(total, generator=g)[:n])
    inputs = run.task.encoder_inputs()
    z = torch.cat(
        [encode(*(frames[k][i : i + 500] for k in inputs)).float().cpu() for i in range(0, n, 500)]
    )
    probe: dict[str, Any] = {"num_frames": n}
    for key in run.task.probe_targets():
        if key in frames.keys() and frames[key].ndim == 2:
            r2 = linear_probe_r2(z, frames[key])
            probe[f"{key}_r2"] = sum(r2) / len(r2)
    return probe


def curve_point(run: RunConfig, trainer: WorldModelTrainer, distance, step_metrics: dict) -> dict:
    """One point of the training-length curve, taken in the middle of training.

    Value quality (except before the last phase of two-level approaches, whose planning cost
    needs the map h) and, in the last phase (joint; Sep's predictor phase; two-level's map
    phase), MPC success with ``eval.curve_episodes`` episodes. Global RNG state is restored, so
    a run with a curve trains exactly like one without.
    """
    phase = trainer.phases[int(step_metrics["phase"])]
    point = {"phase": phase.name, "step": int(step_metrics["phase_step"])}
    tic = time.perf_counter()
    cuda = [run.device.index or 0] if run.device.type == "cuda" else []
    with torch.random.fork_rng(devices=cuda):
        encode = make_encode(trainer.encoder, run.train.bf16)
        last_phase = phase is trainer.phases[-1]
        two_level = trainer.approach.two_level
        measured = last_phase or not two_level
        point["value_quality"] = value_quality(run, encode, distance) if measured else {}
        if last_phase:
            planner = make_planner(run, trainer.predictor, distance, seed=run.seed)
            point["mpc"] = run_mpc(run, encode, planner, run.eval.curve_episodes, False).metrics()
    point["seconds"] = time.perf_counter() - tic
    return point


def save_plots(run: RunConfig, result: MPCResult, encode, distance, trainer, curve, plots: Path):
    """Trajectories, the value landscape (where the task has one), training curves, the curve."""
    from torchrl_jepa.viz import plot_saturation_curve, plot_training_curves

    plots.mkdir(exist_ok=True)
    title = f"{run.approach.name} {run.task.label.upper()}"
    run.task.plot_trajectories(result, plots / "trajectories.png", title=title)
    run.task.plot_value(encode, distance, plots / "value_landscape.png")
    plot_training_curves(trainer.history, plots / "training_curves.png")
    if curve:
        plot_saturation_curve(curve, plots / "saturation_curve.png", title=title)


def run_metrics(
    run: RunConfig,
    scale: str,
    result: MPCResult,
    random_rate: float,
    quality: dict,
    probe: dict,
    trainer: WorldModelTrainer,
    planner,
    curve: list[dict],
    seconds: dict[str, float],
    config: dict,
) -> dict[str, Any]:
    """The ``metrics.json`` of a finished run."""
    p = planner.config
    final = {
        "phase": trainer.phases[-1].name,
        "step": trainer.phases[-1].steps,
        "value_quality": quality,
        "mpc": result.metrics(),
        "final": True,
    }
    return {
        "task": run.task.name,
        "layout": run.task.mode or None,
        "approach": run.approach.name,
        "scale": scale,
        "seed": run.seed,
        "mpc": {**result.metrics(), "random_policy_success_rate": random_rate},
        "value_quality": quality,
        "latent_probe": probe,
        "curve": [*curve, final],
        "final_train": dict(trainer.history[-1]) if trainer.history else {},
        "budget": {
            "num_trajectories": run.data.num_trajectories,
            "encoder": run.model.encoder,
            "train_steps": trainer.total_steps,
            "updates": trainer.updates,  # encoder and predictor updates (Table 2 holds them equal)
            "batch_size": run.train.batch_size,
            "planner": f"K={p.num_samples} H={p.horizon} I={p.iterations}"
            f" replan every {run.eval.replan_every}"
            + (f" ({run.planner.name.upper()})" if run.planner.name != "mppi" else ""),
        },
        "seconds": seconds,
        "config": config,
    }


def _plots(run_dir: Path) -> str:
    plots = sorted(p.relative_to(run_dir).as_posix() for p in run_dir.glob("plots/*.png"))
    return (
        ", ".join(plots)
        if plots
        else "no plots (made with eval.plots=false; force=true redoes the run with them)"
    )


def summary(metrics: dict, run_dir: Path) -> str:
    """The printed report of a finished run."""
    m, b = metrics["mpc"], metrics["budget"]
    vq = metrics.get("value_quality", {})
    layout = f", {metrics['layout']} layout" if metrics.get("layout") else ""
    unit = get_task(metrics["task"]).distance_unit
    steps = m["mean_steps_to_success"]
    probe = metrics.get("latent_probe", {})
    lines = [
        f"{metrics['approach']} on {metrics['task'].upper()}{layout}"
        f" (scale={metrics['scale']}, seed={metrics['seed']})",
        f"  success rate   {m['success_rate']:.3f}  (95% CI {m['success_ci95_low']:.3f}-"
        f"{m['success_ci95_high']:.3f}, {m['episodes']} episodes; random actions:"
        f" {m['random_policy_success_rate']:.3f})",
        f"  final distance {m['mean_final_distance']:.2f} {unit}; steps to success "
        + ("-" if steps is None else f"{steps:.1f}"),
        (
            f"  value quality  Spearman {vq['spearman']:.3f} (opposite sides"
            f" {vq['spearman_cross']:.3f}), Pearson {vq['pearson']:.3f}"
            if vq
            else "  value quality  n/a (no ground-truth distances for this task)"
        ),
        "  latent probe   held-out R² from latents: "
        + ", ".join(f"{k[:-3]} {v:.3f}" for k, v in probe.items() if k.endswith("_r2")),
        f"  budget         data {b['num_trajectories']} traj; {b['encoder']} encoder;"
        f" {b['train_steps']} steps x {b['batch_size']} windows; MPPI {b['planner']}",
        "  wall-clock     " + ", ".join(f"{k} {v:.0f}s" for k, v in metrics["seconds"].items()),
        f"  outputs        {run_dir}/ (metrics.json, checkpoints/)",
        "  plots          " + _plots(Path(run_dir)),
    ]
    for point in metrics.get("curve", []):
        mpc, vq_point = point.get("mpc"), point["value_quality"]
        if point.get("final") or (not vq_point and mpc is None):
            continue
        lines.append(
            f"  curve          {point['phase']} step {point['step']}:"
            + (f" Spearman {vq_point['spearman']:.3f}" if vq_point else "")
            + ("" if mpc is None else f" success {mpc['success_rate']:.3f} ({mpc['episodes']} eps)")
        )
    return "\n".join(lines)
