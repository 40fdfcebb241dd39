"""The shims that read files of earlier versions (torchrl_jepa/compat.py)."""

import json

import torch

from torchrl_jepa import compat
from torchrl_jepa.experiment import RunDir


def test_a_single_earlier_evaluation_reads_as_a_history_of_one(tmp_path):
    run = RunDir(tmp_path / "run")
    run.previous_metrics_path.write_text(json.dumps({"mpc": {"success_rate": 0.4}}))
    assert run.previous_metrics() == [{"mpc": {"success_rate": 0.4}}]
    run.release()


def test_a_run_directory_without_config_full_json_rebuilds_from_hydra_overrides(tmp_path):
    from omegaconf import OmegaConf

    from torchrl_jepa.experiment.run import load_run_config

    (tmp_path / "hydra").mkdir()
    OmegaConf.save(OmegaConf.create(["scale=smoke", "train.steps=3", "task=ws"]),
                   tmp_path / "hydra" / "overrides.yaml")  # fmt: skip
    run = load_run_config(tmp_path, device="cpu")
    assert (run.train.steps, run.task.name, run.model.encoder) == (3, "ws", "tiny")


def test_target_entries_a_loss_no_longer_has_are_dropped():
    state = {"w": torch.zeros(1), "target_encoder_params.net.weight": torch.zeros(1)}
    assert compat.without_unused_targets(state, {"w"}).keys() == {"w"}
    assert compat.without_unused_targets(state, state.keys()).keys() == state.keys()


def test_a_finished_run_without_config_json_is_owned_by_its_metrics_config(tmp_path):
    run = RunDir(tmp_path / "run")
    run.write_metrics({"mpc": {}, "budget": {}, "seconds": {}, "config": {"train": {"steps": 4}}})
    assert run.stored_config() == {"train.steps": 4}
    run.release()
