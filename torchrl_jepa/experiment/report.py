"""What a run measures and reports: MPC evaluation, value quality, latent probes, the random
floor, curve points, plots, ``metrics.json`` and the printed summary."""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from torchrl_jepa.data.storage import gather
from torchrl_jepa.device import machine_record
from torchrl_jepa.experiment.build import make_encode, make_planner
from torchrl_jepa.experiment.config import RunConfig
from torchrl_jepa.experiment.prediction_quality import prediction_quality
from torchrl_jepa.experiment.provenance import code_version
from torchrl_jepa.metrics import linear_probe_r2
from torchrl_jepa.objectives.value_distance import PAPER_HYPERPARAMETERS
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


def value_gamma(run: RunConfig) -> float:
    """The discount of the run's value: its value loss's γ as the config resolved it; for an
    approach without a value loss, the paper's VF γ (Euclidean), which a learned value of it
    would have."""
    gamma = run.train.loss.value.gamma
    return PAPER_HYPERPARAMETERS["euclidean"]["gamma"] if gamma is None else gamma


def value_quality(run: RunConfig, encode, distance) -> dict:
    """Correlation of -V(s, g) with the true shortest-path distance ({} without ground truth);
    the task gets the run's γ (:func:`value_gamma`) for references that need it."""
    return run.task.value_quality(
        encode, distance, run.eval.value_pairs, run.eval.seed + 1, gamma=value_gamma(run)
    )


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


#: candidate action sequences per problem of the run's predictor measure
PREDICTION_CANDIDATES = 16


def prediction(run: RunConfig, encode, predictor, distance) -> dict:
    """The predictor measured where the planner reads it (``{}`` with
    ``eval.prediction_problems=0`` or a task without rollouts): ``eval.prediction_problems``
    problems per layout split, :data:`PREDICTION_CANDIDATES` Gaussian candidates of the
    planner's initial std over its horizon (:func:`~torchrl_jepa.experiment.prediction_quality`)."""
    if run.eval.prediction_problems == 0:
        return {}
    settings = run.planner.settings(run.task)
    return prediction_quality(
        run.task,
        encode,
        predictor,
        distance,
        problems=run.eval.prediction_problems,
        candidates=PREDICTION_CANDIDATES,
        horizon=settings.horizon,
        seed=run.eval.seed + 3,
        action_std=settings.init_std,
    )


def curve_point(run: RunConfig, trainer: WorldModelTrainer, distance, step_metrics: dict) -> dict:
    """One point of the training-length curve (``eval.curve_steps``), taken during training.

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


@dataclass
class RunReport:
    """Everything a finished run reports: :meth:`metrics` is its ``metrics.json``,
    :meth:`save_plots` its ``plots/``."""

    run: RunConfig
    scale: str  # the scale's name (scale_name)
    result: MPCResult  # closed-loop MPC on the evaluation problems
    random_rate: float  # random actions on the same problems
    quality: dict  # value quality (Wall: -V against the true distance)
    probe: dict  # linear probes of the latents
    trainer: WorldModelTrainer
    planner: Any
    curve: list[dict]  # the training-length curve's points
    seconds: dict[str, float]
    config: dict  # the resolved config
    prediction: dict = dataclasses.field(default_factory=dict)  # the predictor without planning

    def metrics(self) -> dict[str, Any]:
        """The ``metrics.json`` of the run."""
        run, trainer, p = self.run, self.trainer, self.planner.config
        final = {
            "phase": trainer.phases[-1].name,
            "step": trainer.phases[-1].steps,
            "value_quality": self.quality,
            "mpc": self.result.metrics(),
            "final": True,
        }
        return {
            "task": run.task.name,
            "layout": run.task.mode or None,
            "approach": run.approach.name,
            "scale": self.scale,
            "seed": run.seed,
            "mpc": {**self.result.metrics(), "random_policy_success_rate": self.random_rate},
            "value_quality": self.quality,
            "latent_probe": self.probe,
            "prediction_quality": self.prediction,
            "curve": [*self.curve, final],
            "final_train": dict(trainer.history[-1]) if trainer.history else {},
            "budget": {
                "num_trajectories": run.data.num_trajectories,
                "data_source": run.data.source,
                "distinct_trajectories": run.data.distinct_trajectories(trainer.total_steps),
                "encoder": run.model.encoder,
                "train_steps": trainer.total_steps,
                "updates": trainer.updates,  # encoder and predictor updates (Table 2: equal)
                # the run whose encoder phase this one started from (its E encoder updates)
                "encoder_from": run.train.encoder_from,
                "batch_size": run.train.batch_size,
                "planner": f"K={p.num_samples} H={p.horizon} I={p.iterations}"
                f" replan every {run.eval.replan_every}",
                "planner_name": run.planner.name,  # the planner used (planner.name)
                "planner_settings": dataclasses.asdict(p),  # all its settings, resolved
            },
            "seconds": dict(self.seconds),
            "machine": machine_record(run.device),  # of the session that wrote this file
            "code": code_version(),  # the package version and git commit that computed it
            "config": self.config,
        }

    def save_plots(self, encode, distance, plots: Path) -> None:
        """Trajectories, the value landscape (where the task has one), the training curves and
        the training-length curve (if it has points)."""
        from torchrl_jepa.experiment.plots import plot_training_curves, plot_training_length_curve

        plots.mkdir(exist_ok=True)
        task, title = self.run.task, f"{self.run.approach.name} {self.run.task.label.upper()}"
        task.plot_trajectories(self.result, plots / "trajectories.png", title=title)
        task.plot_value(encode, distance, plots / "value_landscape.png")
        plot_training_curves(self.trainer.history, plots / "training_curves.png")
        if self.curve:
            plot_training_length_curve(self.curve, plots / "training_length_curve.png", title=title)


def _plots(run_dir: Path) -> str:
    plots = sorted(p.relative_to(run_dir).as_posix() for p in run_dir.glob("plots/*.png"))
    return (
        ", ".join(plots)
        if plots
        else "no plots (made with eval.plots=false; force=true redoes the run with them)"
    )


def _solvable_line(mpc: dict) -> list[str]:
    """The solvable episodes' line, where some episodes could not be solved (a closed door)."""
    if "solvable_fraction" not in mpc:
        return []
    rate = mpc["success_rate_solvable"]
    return [
        f"  solvable       {mpc['solvable_fraction']:.3f} of the episodes; success rate among"
        " them " + ("-" if rate is None else f"{rate:.3f}")
    ]


def _prediction_line(quality: dict) -> list[str]:
    """The predictor's line (:func:`prediction`), where it was measured."""
    if not quality:
        return []
    e, t = quality["eval"], quality["train"]
    return [
        f"  predictor      relative error {e['relative_error']:.3f} after {quality['horizon']}"
        f" steps (data layouts {t['relative_error']:.3f}), cost Spearman"
        f" {e['cost_spearman']:.3f} over {quality['candidates']} candidates"
    ]


def _encoder_from_line(budget: dict) -> list[str]:
    """The source's line, for a run started after another's encoder phase."""
    if budget.get("encoder_from") is None:
        return []
    steps = budget.get("updates", {}).get("encoder", "its")
    return [f"  encoder from   {budget['encoder_from']} ({steps} encoder steps made there)"]


def _planner_name(budget: dict) -> str:
    """The planner a run used: ``budget.planner_name``; runs stored before it named a planner
    other than MPPI in the budget's text (``... (CEM)``)."""
    return budget.get("planner_name", "mppi").upper()


def summary(metrics: dict, run_dir: Path) -> str:
    """The printed report of a finished run."""
    m, b = metrics["mpc"], metrics["budget"]
    vq = metrics.get("value_quality", {})
    layout = f", {metrics['layout']} layout" if metrics.get("layout") else ""
    task = get_task(metrics["task"])
    unit = task.distance_unit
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
        *_solvable_line(m),
        "  value quality  " + task.value_quality_summary(vq),
        "  latent probe   held-out R² from latents: "
        + ", ".join(f"{k[:-3]} {v:.3f}" for k, v in probe.items() if k.endswith("_r2")),
        f"  budget         data {b['num_trajectories']} traj; {b['encoder']} encoder;"
        f" {b['train_steps']} steps x {b['batch_size']} windows;"
        f" {_planner_name(b)} {b['planner']}",
        *_prediction_line(metrics.get("prediction_quality", {})),
        *_encoder_from_line(b),
        "  wall-clock     " + ", ".join(f"{k} {v:.0f}s" for k, v in metrics["seconds"].items()),
        f"  outputs        {run_dir}/ (metrics.json, checkpoints/)",
        "  plots          " + _plots(Path(run_dir)),
    ]
    key = task.value_quality_metric or ""
    for point in metrics.get("curve", []):
        mpc, vq_point = point.get("mpc"), point["value_quality"]
        if point.get("final") or (not vq_point and mpc is None):
            continue
        lines.append(
            f"  curve          {point['phase']} step {point['step']}:"
            + (f" {key.capitalize()} {vq_point[key]:.3f}" if key in vq_point else "")
            + ("" if mpc is None else f" success {mpc['success_rate']:.3f} ({mpc['episodes']} eps)")
        )
    return "\n".join(lines)
