"""The shims that read files of earlier versions (torchrl_jepa/compat.py): those of files in
results/ (run directories without config.json, configs stored before the value settings were
resolved)."""

import json

import pytest

from torchrl_jepa import compat
from torchrl_jepa.experiment import RunDir, RunDirConflict


def test_a_run_directory_without_config_full_json_is_refused(tmp_path):
    """The hydra-overrides shim went with the last such directory: results/ has none."""
    from torchrl_jepa.experiment.run import load_run_config

    (tmp_path / "hydra").mkdir()
    with pytest.raises(RunDirConflict, match="it has no config.full.json"):
        load_run_config(tmp_path, device="cpu")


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
    assert new == {"approach.name": "VF_quasi", "train.loss.value.gamma": 0.98,
                   "train.loss.value.expectile": 0.6, "train.loss.value.per_distance": None,
                   "train.steps": 300}  # fmt: skip
    assert compat.resolved_value_settings(new) == new  # the new form passes unchanged
    set_directly = {"approach.name": "VF", "train.gamma": 0.99, "train.expectile": None,
                    "train.value_defaults": None}  # fmt: skip
    assert compat.resolved_value_settings(set_directly)["train.loss.value.expectile"] == 0.8
    no_value = {"approach.name": "pred_VCReg", "train.gamma": 0.98, "train.expectile": 0.7}
    assert compat.resolved_value_settings(no_value)["train.loss.value.gamma"] is None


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
    with pytest.raises(RunDirConflict, match=r"train.loss.value.gamma: 0.98 -> 0.93"):
        RunDir(tmp_path / "run", config=other)


def test_the_train_keys_before_the_blocks_are_read_under_their_new_names():
    """Configs stored before train got its blocks (train.lr, train.gamma, ...) read as the new
    keys, flat (config.json) or nested (config.full.json); new configs pass unchanged."""
    flat = {"train.lr": 0.001, "train.value_defaults.iqe.gamma": 0.9, "train.steps": 3}
    assert compat.renamed_keys(flat) == {
        "train.optim.lr": 0.001,
        "train.loss.value.per_distance.iqe.gamma": 0.9,
        "train.steps": 3,
    }
    nested = {"seed": 0, "train": {"lr": 0.001, "vcreg_over": "batch", "idm_coeff": 1.0,
                                   "steps": 3, "value_defaults": {"iqe": {"gamma": 0.9}}}}  # fmt: skip
    assert compat.renamed_keys(nested) == {
        "seed": 0,
        "train": {
            "optim": {"lr": 0.001},
            "loss": {"vcreg": {"over": "batch"}, "idm": {"coeff": 1.0},
                     "value": {"per_distance": {"iqe": {"gamma": 0.9}}}},
            "steps": 3,
        },
    }  # fmt: skip
    renamed = compat.renamed_keys(nested)
    assert compat.renamed_keys(renamed) == renamed


def test_an_old_train_key_on_the_command_line_names_its_new_key(capsys):
    from torchrl_jepa.experiment.cli import refuse_renamed_keys

    refuse_renamed_keys(["train.steps=3", "train.optim.lr=0.1"])  # new keys pass
    with pytest.raises(SystemExit) as exit_:
        refuse_renamed_keys(["seed=1", "train.lr=0.1"])
    assert exit_.value.code == 2
    assert "train.lr is now train.optim.lr" in capsys.readouterr().err
