"""Train a value-guided JEPA world model on offline Wall data, then plan with MPPI.

    python recipes/offline_vf_jepa.py                       # VF_quasi on WB, scale=default
    python recipes/offline_vf_jepa.py task=ws approach=VF seed=3 train.steps=2000
    python recipes/offline_vf_jepa.py scale=cpu logger=csv

Pipeline: dataset (generated and cached if missing) -> training (Sep or joint, per the approach)
-> closed-loop MPC evaluation -> value-quality metric -> plots and ``metrics.json``. Re-running
the same command resumes from the last checkpoint of its run directory (``resume=true``), also
after ``kill -9``; a finished run is reported, not redone (``force=true`` redoes it).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import hydra
import torch
from omegaconf import DictConfig, OmegaConf

sys.path.insert(0, str(Path(__file__).resolve().parent))

from utils import (  # noqa: E402
    atomic_torch_save,
    atomic_write_json,
    make_dataset,
    make_encode,
    make_models,
    make_planner,
    make_trainer,
    validate_config,
)

from torchrl_jepa.metrics import linear_probe_r2  # noqa: E402
from torchrl_jepa.planners.mpc import MPCResult, evaluate  # noqa: E402
from torchrl_jepa.tasks import register_config_resolvers, task_from_config  # noqa: E402
from torchrl_jepa.training import WindowSampler  # noqa: E402
from torchrl_jepa.viz import plot_saturation_curve, plot_training_curves  # noqa: E402

register_config_resolvers()


def make_loggers(cfg: DictConfig, run_dir: Path):
    """torchrl.record loggers: wandb (offline by default) and/or CSV, per ``cfg.logger``."""
    from torchrl.record.loggers import get_logger

    loggers = []
    name = f"{cfg.task.name}-{cfg.approach.name}-{cfg.scale_name}-seed{cfg.seed}"
    if cfg.logger.backend in ("wandb", "csv"):
        loggers.append(get_logger("csv", logger_name=str(run_dir / "logs"), experiment_name=name))
    if cfg.logger.backend == "wandb":
        wandb_kwargs = {
            "mode": cfg.logger.mode,
            "project": cfg.logger.project,
            "dir": str(run_dir),
            "id": name.replace(".", "_"),
            "resume": "allow",
        }
        loggers.append(
            get_logger(
                "wandb", logger_name=str(run_dir), experiment_name=name, wandb_kwargs=wandb_kwargs
            )
        )
    for logger in loggers:
        logger.log_hparams(OmegaConf.to_container(cfg, resolve=True))
    return loggers


def run_mpc(cfg: DictConfig, encode, planner, episodes: int, progress: bool = True) -> MPCResult:
    """Closed-loop MPC on the task's fixed evaluation problems."""
    return evaluate(
        task_from_config(cfg.task),
        encode,
        planner,
        episodes=episodes,
        seed=cfg.eval.seed,
        replan_every=cfg.eval.replan_every,
        chunk=cfg.eval.chunk,
        progress=progress,
    )


def random_success(cfg: DictConfig) -> float:
    """Success rate of random actions on the same problems (the floor to compare with)."""
    return task_from_config(cfg.task).random_policy_success(cfg.eval.episodes, cfg.eval.seed)


def value_quality(cfg: DictConfig, encode, planning_distance) -> dict:
    """Correlation of -V(s, g) with the true shortest-path distance ({} without ground truth)."""
    return task_from_config(cfg.task).value_quality(
        encode, planning_distance, num_pairs=cfg.eval.value_pairs, seed=cfg.eval.seed + 1
    )


@torch.no_grad()
def latent_probe(cfg: DictConfig, encode, dataset) -> dict:
    """What the latents carry linearly: held-out R² of ridge probes from ``eval.probe_frames``
    random training frames' latents to the agent position and, on Wall, the layout (wall x, door
    y, random layouts only); each the mean over its coordinates."""
    task = task_from_config(cfg.task)
    total = dataset.data.batch_size[0]
    n = min(int(cfg.eval.probe_frames), total)
    if n < 6:
        return {}
    g = torch.Generator().manual_seed(cfg.eval.seed + 2)
    frames = dataset.data[torch.randperm(total, generator=g)[:n]]
    inputs = task.encoder_inputs()
    z = torch.cat(
        [encode(*(frames[k][i : i + 500] for k in inputs)).float() for i in range(0, n, 500)]
    )
    probe = {"num_frames": n}
    for key in task.probe_targets():
        if key in frames.keys() and frames[key].ndim == 2:
            r2 = linear_probe_r2(z, frames[key])
            probe[f"{key}_r2"] = sum(r2) / len(r2)
    return probe


def evaluate_snapshot(cfg: DictConfig, trainer, planning_distance, step_metrics: dict) -> dict:
    """One point of the training-length curve, taken in the middle of training.

    Value quality (except before the last phase of two-level approaches, whose planning cost
    needs the map h) and, in the last phase (joint; Sep's predictor phase; two-level's map
    phase), MPC success with ``eval.curve_episodes`` episodes. Global RNG state is restored, so
    a run with a curve trains exactly like one without.
    """
    phase = trainer.phases[int(step_metrics["phase"])]
    phase_start = sum(p.steps for p in trainer.phases[: int(step_metrics["phase"])])
    point = {"phase": phase.name, "step": trainer.global_step - phase_start}
    tic = time.perf_counter()
    with torch.random.fork_rng(devices=[]):
        encode = make_encode(trainer.encoder, cfg.train.bf16)
        last_phase = phase is trainer.phases[-1]
        two_level = trainer.approach.two_level
        point["value_quality"] = (
            value_quality(cfg, encode, planning_distance) if last_phase or not two_level else {}
        )
        if last_phase:
            planner = make_planner(cfg, trainer.predictor, planning_distance, seed=cfg.seed)
            result = run_mpc(cfg, encode, planner, cfg.eval.curve_episodes, progress=False)
            point["mpc"] = result.metrics()
    point["seconds"] = time.perf_counter() - tic
    return point


def summary(metrics: dict, run_dir: Path) -> str:
    m, b = metrics["mpc"], metrics["budget"]
    vq = metrics.get("value_quality", {})
    layout = f", {metrics['layout']} layout" if metrics.get("layout") else ""
    unit = "cells" if metrics["task"] == "maze" else "px"
    lines = [
        f"{metrics['approach']} on {metrics['task'].upper()}{layout}"
        f" (scale={metrics['scale']}, seed={metrics['seed']})",
        f"  success rate   {m['success_rate']:.3f}  (95% CI {m['success_ci95_low']:.3f}-{m['success_ci95_high']:.3f},"
        f" {m['episodes']} episodes; random actions: {m['random_policy_success_rate']:.3f})",
        f"  final distance {m['mean_final_distance']:.2f} {unit};"
        " steps to success "
        + ("-" if m["mean_steps_to_success"] is None else f"{m['mean_steps_to_success']:.1f}"),
        (
            f"  value quality  Spearman {vq['spearman']:.3f} (opposite sides"
            f" {vq['spearman_cross']:.3f}), Pearson {vq['pearson']:.3f}"
            if vq
            else "  value quality  n/a (no ground-truth distances for this task)"
        ),
        (
            "  latent probe   held-out R² from latents: "
            + ", ".join(
                f"{k[:-3]} {v:.3f}"
                for k, v in metrics.get("latent_probe", {}).items()
                if k.endswith("_r2")
            )
        ),
        f"  budget         data {b['num_trajectories']} traj; {b['encoder']} encoder; {b['train_steps']} steps x"
        f" {b['batch_size']} windows; MPPI {b['planner']}",
        "  wall-clock     " + ", ".join(f"{k} {v:.0f}s" for k, v in metrics["seconds"].items()),
        f"  outputs        {run_dir}/ (metrics.json, plots/*.png, checkpoints/)",
    ]
    for point in metrics.get("curve", []):
        mpc = point.get("mpc")
        if point.get("final"):
            continue
        vq_point = point["value_quality"]
        if not vq_point and mpc is None:
            continue
        lines.append(
            f"  curve          {point['phase']} step {point['step']}:"
            + (f" Spearman {vq_point['spearman']:.3f}" if vq_point else "")
            + ("" if mpc is None else f" success {mpc['success_rate']:.3f} ({mpc['episodes']} eps)")
        )
    return "\n".join(lines)


@hydra.main(config_path="config", config_name="offline_vf_jepa", version_base="1.3")
def main(cfg: DictConfig) -> dict:
    approach = validate_config(cfg)
    torch.set_num_threads(cfg.train.threads)
    run_dir = Path(cfg.run_dir)
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    metrics_path = run_dir / "metrics.json"
    if metrics_path.exists() and cfg.resume and not cfg.force:
        import json

        try:
            metrics = json.loads(metrics_path.read_text())
            print(f"finished run found (force=true to redo it)\n{summary(metrics, run_dir)}")
            return metrics
        except (json.JSONDecodeError, KeyError, TypeError):  # not a finished run: redo its end
            print(f"{metrics_path} is unreadable; finishing the run again from its checkpoint")
    seconds: dict[str, float] = {}

    # ---- data
    tic = time.perf_counter()
    dataset = make_dataset(cfg)
    seconds["data"] = time.perf_counter() - tic

    # ---- models and training (resumable)
    torch.manual_seed(cfg.seed)
    models = make_models(cfg, approach)
    encoder, predictor, planning_distance = (
        models.encoder,
        models.predictor,
        models.planning_distance,
    )
    trainer = make_trainer(cfg, approach, models)
    sampler_rng = torch.Generator().manual_seed(cfg.seed)
    ckpt_path = run_dir / "checkpoints" / "last.pt"
    curve: list[dict] = []  # training-length curve points (eval.curve_steps)
    if cfg.resume and ckpt_path.exists():
        state = torch.load(ckpt_path, weights_only=False)
        trainer.load_state_dict(state["trainer"])
        sampler_rng.set_state(state["sampler_rng"])
        seconds["train_before_resume"] = state["train_seconds"]
        curve = state.get("curve", [])
        print(f"resuming from {ckpt_path} at step {trainer.global_step}/{trainer.total_steps}")
    sample = WindowSampler(  # frames; latents encoded once for a frozen-encoder phase
        trainer,
        dataset,
        cfg.train.batch_size,
        cfg.train.slice_len,
        generator=sampler_rng,
        bf16=cfg.train.bf16,
    )
    loggers = make_loggers(cfg, run_dir)
    tic = time.perf_counter()
    elapsed_before = seconds.pop("train_before_resume", 0.0)

    curve_steps = set(cfg.eval.curve_steps)
    curve_seconds = 0.0  # spent on curve points in this process: not training time

    def checkpoint():
        state = {
            "trainer": trainer.state_dict(),
            "sampler_rng": sampler_rng.get_state(),
            "train_seconds": elapsed_before + time.perf_counter() - tic - curve_seconds,
            "curve": curve,
        }
        atomic_torch_save(state, ckpt_path)
        return state["train_seconds"]

    def on_step(trainer, step_metrics):
        nonlocal curve_seconds
        step = trainer.global_step
        if step % 10 == 0 or trainer.done:
            for logger in loggers:
                logger.log_metrics({f"train/{k}": v for k, v in step_metrics.items()}, step)
        phase_start = sum(p.steps for p in trainer.phases[: int(step_metrics["phase"])])
        if step - phase_start in curve_steps and not trainer.done:
            point = evaluate_snapshot(cfg, trainer, planning_distance, step_metrics)
            curve.append(point)
            curve_seconds += point["seconds"]
            checkpoint()  # the point is never recomputed after a resume
        elif step % cfg.train.checkpoint_every == 0 and not trainer.done:
            checkpoint()

    trainer.fit(sample, on_step=on_step)
    seconds["train"] = checkpoint()
    if curve:
        seconds["curve"] = sum(p["seconds"] for p in curve)

    # ---- closed-loop MPC evaluation
    tic = time.perf_counter()
    encode = make_encode(encoder, cfg.train.bf16)
    planner = make_planner(cfg, predictor, planning_distance, seed=cfg.seed)
    result = run_mpc(cfg, encode, planner, cfg.eval.episodes)
    random_rate = random_success(cfg)
    seconds["eval"] = time.perf_counter() - tic

    # ---- value quality: -V(s, g) against the true shortest-path distance on held-out pairs
    tic = time.perf_counter()
    quality = value_quality(cfg, encode, planning_distance)
    probe = latent_probe(cfg, encode, dataset)
    seconds["value_quality"] = time.perf_counter() - tic

    # ---- plots
    tic = time.perf_counter()
    plots = run_dir / "plots"
    plots.mkdir(exist_ok=True)
    if cfg.eval.plots:
        task = task_from_config(cfg.task)
        title = f"{approach.name} {task.label.upper()}"
        task.plot_trajectories(result, plots / "trajectories.png", title=title)
        task.plot_value(encode, planning_distance, plots / "value_landscape.png")
        plot_training_curves(trainer.history, plots / "training_curves.png")
        if curve:
            plot_saturation_curve(curve, plots / "saturation_curve.png", title=title)
    seconds["plots"] = time.perf_counter() - tic

    planner_cfg = planner.config
    metrics = {
        "task": cfg.task.name,
        "layout": task_from_config(cfg.task).mode or None,
        "approach": approach.name,
        "scale": cfg.scale_name,
        "seed": cfg.seed,
        "mpc": {**result.metrics(), "random_policy_success_rate": random_rate},
        "value_quality": quality,
        "latent_probe": probe,
        "curve": curve
        + [
            {
                "phase": trainer.phases[-1].name,
                "step": trainer.phases[-1].steps,
                "value_quality": quality,
                "mpc": result.metrics(),
                "final": True,
            }
        ],
        "final_train": {k: v for k, v in trainer.history[-1].items()} if trainer.history else {},
        "budget": {
            "num_trajectories": cfg.data.num_trajectories,
            "encoder": cfg.model.encoder,
            "train_steps": trainer.total_steps,
            "batch_size": cfg.train.batch_size,
            "planner": f"K={planner_cfg.num_samples} H={planner_cfg.horizon} I={planner_cfg.iterations}"
            f" replan every {cfg.eval.replan_every}",
        },
        "seconds": seconds,
        "config": OmegaConf.to_container(cfg, resolve=True),
    }
    for logger in loggers:
        scalars = {
            f"eval/{k}": v for k, v in {**result.metrics(), **quality}.items() if v is not None
        }
        logger.log_metrics(scalars, trainer.global_step)
    atomic_write_json(metrics_path, metrics)
    print(summary(metrics, run_dir))
    return metrics


if __name__ == "__main__":
    main()
