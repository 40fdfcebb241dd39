"""Train a value-guided JEPA world model on offline trajectories, then plan with MPPI.

    python recipes/offline_vf_jepa.py                       # VF_quasi on WB (fixed layout), scale=default
    python recipes/offline_vf_jepa.py task=ws approach=VF seed=3 train.steps=2000
    python recipes/offline_vf_jepa.py task.layout=random train.loss.value.goals=trajectory
    python recipes/offline_vf_jepa.py scale=cpu logger=csv
    python recipes/offline_vf_jepa.py approach=VF train.predictor_steps=1200 \
        train.encoder_from=outputs/wb-fixed/VF/default-seed0 run_dir=outputs/VF-p1200  # predictor only

Pipeline: config -> task -> data (generated and cached if missing) -> models -> training (Sep
or joint, per the approach) -> closed-loop MPC evaluation -> value quality, latent probes ->
plots and ``metrics.json``. Re-running the same command resumes from the last checkpoint of its
run directory (``resume=true``), also after ``kill -9``; a finished run is reported, not redone
(``force=true`` redoes it). One process writes a run directory at a time, and a refused run
(another configuration, a bad setting, a busy directory) prints why, changes nothing there, and
exits with code 2. ``train.encoder_from`` (Sep approaches) starts after the encoder phase of a
finished run whose encoder settings are this run's (:mod:`torchrl_jepa.experiment.encoder_source`).
SIGTERM or Ctrl-C during training checkpoints the step reached and exits with code 143 / 130
(re-running resumes from there); elsewhere it exits at once, in one line.
The building blocks live in :mod:`torchrl_jepa.experiment`.
"""

from __future__ import annotations

import sys

import hydra
import torch
from omegaconf import DictConfig

from torchrl_jepa.device import configure_device
from torchrl_jepa.experiment import (
    RunDir,
    RunReport,
    Stopwatch,
    TrainingHook,
    check_cached_dataset,
    curve_point,
    expected_errors_exit,
    latent_probe,
    load_config,
    make_dataset,
    make_encode,
    make_loggers,
    make_models,
    make_planner,
    make_sampler,
    make_trainer,
    prediction,
    run_mpc,
    stored_config,
    summary,
    value_quality,
)
from torchrl_jepa.experiment.cli import refuse_renamed_keys
from torchrl_jepa.experiment.encoder_source import (
    EncoderSource,
    needs_source,
    open_encoder_source,
    start_from_encoder,
)
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.interrupt import at_step_boundaries

register_config_resolvers()  # ${task_attr:...} in the yaml reads the task's defaults


@hydra.main(config_path="config", config_name="offline_vf_jepa", version_base="1.3")
@expected_errors_exit
def main(cfg: DictConfig) -> dict:
    return train_and_evaluate(cfg)


def train_and_evaluate(cfg: DictConfig) -> dict:
    """The recipe on a composed config: returns the run's metrics."""
    # ---- config: every group validated before any work
    run = load_config(cfg)
    config = stored_config(cfg, run)
    check_cached_dataset(run)  # a damaged meta.json is refused before the run folder is claimed
    # train.encoder_from: a finished run, checked; only when this run starts afresh
    fresh = needs_source(run, cfg.run_dir, cfg.resume, cfg.force)
    source = open_encoder_source(run, config) if fresh else None
    with RunDir(cfg.run_dir, resume=cfg.resume, force=cfg.force, config=config) as run_dir:
        return _run(cfg, run, config, run_dir, source)


def _run(cfg: DictConfig, run, config: dict, run_dir: RunDir, source: EncoderSource | None) -> dict:
    task, seconds = run.task, Stopwatch()
    torch.set_num_threads(run.train.threads)
    configure_device(run.device)
    if (finished := run_dir.finished_metrics()) is not None:
        print(f"finished run found (force=true to redo it)\n{summary(finished, run_dir.path)}")
        return finished

    # ---- data
    with seconds("data"):
        dataset = make_dataset(run)

    # ---- models and training (resumable)
    torch.manual_seed(run.seed)
    models = make_models(run)
    trainer = make_trainer(run, models)
    sampler_rng = torch.Generator().manual_seed(run.seed)
    run_dir.restore(trainer, sampler_rng)
    skipped = start_from_encoder(run, config, source, trainer)  # E if fresh and encoder_from
    sampler = make_sampler(run, trainer, dataset, sampler_rng, skip=skipped)
    wandb = {"mode": cfg.logger.mode, "project": cfg.logger.project}
    loggers = make_loggers(run_dir.path, cfg.logger.backend, config, wandb)
    run_dir.record_outputs()  # the loggers' files: what resume=false may remove later
    hook = TrainingHook(
        run_dir,
        sampler_rng,
        loggers,
        run.train.checkpoint_every,
        run.eval.curve_steps,
        snapshot=lambda tr, step: curve_point(run, tr, models.planning_distance, step),
    )
    with at_step_boundaries():  # SIGTERM/SIGINT: the hook checkpoints after the step, then stops
        trainer.fit(sampler, on_step=hook)
    hook.checkpoint(trainer)  # the finished state
    seconds["train"] = hook.train_seconds()
    if sampler.encode_seconds:  # the one-off part of train (projections scale the rest)
        seconds["train_encode_latents"] = sampler.encode_seconds
    if run_dir.curve:
        seconds["curve"] = sum(p["seconds"] for p in run_dir.curve)

    # ---- closed-loop MPC evaluation
    with seconds("eval"):
        encode = make_encode(models.encoder, run.train.bf16)
        planner = make_planner(run, models.predictor, models.planning_distance, seed=run.seed)
        result = run_mpc(run, encode, planner, run.eval.episodes)
        random_rate = task.random_policy_success(run.eval.episodes, run.eval.seed)

    # ---- value quality (-V(s, g) against the true distance) and latent probes
    with seconds("value_quality"):
        quality = value_quality(run, encode, models.planning_distance)
        probe = latent_probe(run, encode, dataset)
    with seconds("prediction_quality"):
        predicted = prediction(run, encode, models.predictor, models.planning_distance)

    # ---- plots, metrics.json, summary
    report = RunReport(
        run, cfg.scale_name, result, random_rate, quality, probe, trainer, planner,
        run_dir.curve, seconds, config, predicted,
    )  # fmt: skip
    with seconds("plots"):
        (run_dir.path / "plots").mkdir(exist_ok=True)
        if run.eval.plots:
            report.save_plots(encode, models.planning_distance, run_dir.path / "plots")
    metrics = report.metrics()
    for logger in loggers:
        scalars = {**result.metrics(), **quality}
        numbers = {f"eval/{k}": v for k, v in scalars.items() if isinstance(v, (int, float))}
        logger.log_metrics(numbers, trainer.global_step)  # not the None or text entries
    run_dir.write_metrics(metrics)
    print(summary(metrics, run_dir.path))
    return metrics


if __name__ == "__main__":
    refuse_renamed_keys(sys.argv[1:])  # train.lr=... names train.optim.lr (hydra would not)
    main()
