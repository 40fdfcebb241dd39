"""The shims that read files of earlier versions (torchrl_jepa/compat.py)."""

import json

import pytest
import torch

from torchrl_jepa import compat
from torchrl_jepa.experiment import RunDir, RunDirConflict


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


def test_value_settings_of_a_config_stored_before_they_were_resolved():
    """Before 2026-12-17 config.json held train.gamma as set (None: the distance's default) and
    the value_defaults; read now, it is the values the value loss used."""
    old = {"approach.name": "VF_quasi", "train.gamma": None, "train.expectile": None,
           "train.value_defaults.iqe.gamma": 0.98, "train.steps": 300}  # fmt: skip
    new = compat.resolved_value_settings(old)
    assert new == {"approach.name": "VF_quasi", "train.gamma": 0.98, "train.expectile": 0.6,
                   "train.value_defaults": None, "train.steps": 300}  # fmt: skip
    assert compat.resolved_value_settings(new) == new  # the new form passes unchanged
    set_directly = {"approach.name": "VF", "train.gamma": 0.99, "train.expectile": None,
                    "train.value_defaults": None}  # fmt: skip
    assert compat.resolved_value_settings(set_directly)["train.expectile"] == 0.8
    no_value = {"approach.name": "pred_VCReg", "train.gamma": 0.98, "train.expectile": 0.7}
    assert compat.resolved_value_settings(no_value)["train.gamma"] is None


def test_a_run_stored_before_then_resumed_with_the_same_settings_is_not_refused(tmp_path):
    old = {
        "approach.name": "VF_quasi",
        "train.gamma": None,
        "train.expectile": None,
        "train.value_defaults.iqe.gamma": 0.98,
        "train.value_defaults.iqe.expectile": 0.8,
    }
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.json").write_text(json.dumps(old))  # as written before
    now = {"approach": {"name": "VF_quasi"},
           "train": {"gamma": 0.98, "expectile": 0.8, "value_defaults": None}}  # fmt: skip
    RunDir(tmp_path / "run", config=now).release()  # RunDirConflict if they differed
    other = {"approach": {"name": "VF_quasi"},
             "train": {"gamma": 0.93, "expectile": 0.8, "value_defaults": None}}  # fmt: skip
    with pytest.raises(RunDirConflict, match=r"train.gamma: 0.98 -> 0.93"):
        RunDir(tmp_path / "run", config=other)
