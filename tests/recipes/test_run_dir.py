"""RunDir: which metrics.json counts as a finished run."""

import json

import pytest
import torch

from torchrl_jepa.experiment import RunDir


def test_only_a_complete_metrics_file_marks_a_finished_run(tmp_path, capsys):
    run = RunDir(tmp_path / "run")
    assert run.finished_metrics() is None and (tmp_path / "run" / "checkpoints").is_dir()
    run.metrics_path.write_text('{"mpc": {"success_rate": 0.5}')  # truncated
    assert run.finished_metrics() is None and "unreadable" in capsys.readouterr().out
    run.metrics_path.write_text(json.dumps({"mpc": {}}))  # parses, but not a finished run's
    assert run.finished_metrics() is None
    full = {"mpc": {}, "budget": {}, "seconds": {}}
    run.write_metrics(full)
    assert run.finished_metrics() == full
    assert RunDir(tmp_path / "run", force=True).finished_metrics() is None
    assert RunDir(tmp_path / "run", resume=False).finished_metrics() is None


# ---- a run directory belongs to one configuration

CONFIG = {
    "seed": 0,
    "train": {"steps": 300, "threads": 2, "lr": 0.0028},
    "planner": {"num_samples": 200},
    "logger": {"backend": "csv"},
    "run_dir": "outputs/x",
}


def _changed(**changes):
    config = json.loads(json.dumps(CONFIG))
    for key, value in changes.items():
        group, field = key.split("__")
        config[group][field] = value
    return config


def test_re_entering_with_a_changed_setting_lists_the_keys(tmp_path):
    from torchrl_jepa.experiment import RunDirConflict

    RunDir(tmp_path / "run", config=CONFIG).write_metrics({"mpc": {}, "budget": {}, "seconds": {}})
    with pytest.raises(RunDirConflict) as err:
        RunDir(tmp_path / "run", config=_changed(train__steps=600, planner__num_samples=50))
    message = str(err.value)
    assert "train.steps: 300 -> 600" in message and "planner.num_samples: 200 -> 50" in message
    assert "run_dir=" in message and "resume=false" in message and "lr" not in message
    with pytest.raises(RunDirConflict):  # force redoes a finished run of the same config only
        RunDir(tmp_path / "run", force=True, config=_changed(train__steps=600))
    # settings that cannot change results
    run = RunDir(tmp_path / "run", config=_changed(train__threads=1, logger__backend="wandb"))
    assert run.finished_metrics() is not None


def test_changed_evaluation_settings_re_evaluate_and_keep_the_earlier_numbers(tmp_path, capsys):
    run = RunDir(tmp_path / "run", config=CONFIG)
    run.write_metrics({"mpc": {"success_rate": 0.5}, "budget": {}, "seconds": {}})
    run.checkpoint_path.write_bytes(b"the trained model")
    again = RunDir(tmp_path / "run", config=_changed(planner__num_samples=50))
    assert again.finished_metrics() is None, "the run is evaluated again"
    assert "re-evaluating" in capsys.readouterr().out
    (earlier,) = json.loads(again.previous_metrics_path.read_text())
    assert earlier["mpc"]["success_rate"] == 0.5
    assert json.loads(again.config_path.read_text())["planner.num_samples"] == 50


def test_resume_false_discards_the_earlier_run(tmp_path, capsys):
    run = RunDir(tmp_path / "run", config=CONFIG)
    run.write_metrics({"mpc": {}, "budget": {}, "seconds": {}})
    run.checkpoint_path.write_bytes(b"old")
    run = RunDir(tmp_path / "run", resume=False, config=_changed(train__steps=600))
    assert not run.metrics_path.exists() and not run.checkpoint_path.exists()
    out = capsys.readouterr().out
    assert "discarded the earlier run" in out and "removed the 2 files" in out, out
    assert json.loads(run.config_path.read_text())["train.steps"] == 600
    assert RunDir(tmp_path / "run", config=_changed(train__steps=600)).finished_metrics() is None


def test_directories_written_before_config_json_are_checked_against_metrics(tmp_path):
    from torchrl_jepa.experiment import RunDirConflict

    legacy = tmp_path / "run"
    legacy.mkdir()
    full = {"mpc": {}, "budget": {}, "seconds": {}, "config": CONFIG}
    (legacy / "metrics.json").write_text(json.dumps(full))
    with pytest.raises(RunDirConflict, match=r"train\.steps: 300 -> 600"):
        RunDir(legacy, config=_changed(train__steps=600))
    # a key a later version added (absent from the old record) does not count
    newer = {**CONFIG, "train": {**CONFIG["train"], "goals": "batch"}}
    assert RunDir(legacy, config=newer).finished_metrics() is not None
    bare = tmp_path / "bare"
    (bare / "checkpoints").mkdir(parents=True)
    (bare / "checkpoints" / "last.pt").write_bytes(b"x")
    with pytest.warns(UserWarning, match="written without its config"):
        RunDir(bare, config=CONFIG)


# ---- checkpoints: the previous one is kept; a corrupt last.pt falls back to it


class _Trainer:
    """The part of WorldModelTrainer that RunDir's checkpoints touch."""

    def __init__(self, step=0):
        self.global_step, self.total_steps = step, 100

    def state_dict(self):
        return {"step": self.global_step}

    def load_state_dict(self, state):
        self.global_step = state["step"]


def _two_checkpoints(path):
    run = RunDir(path)
    rng = torch.Generator().manual_seed(0)
    run.save_checkpoint(_Trainer(10), rng, 1.0)
    run.save_checkpoint(_Trainer(20), rng, 2.0)
    return run


def test_the_previous_checkpoint_is_kept_and_the_last_resumes(tmp_path):
    run = _two_checkpoints(tmp_path / "run")
    assert run.previous_checkpoint_path.exists()
    killed = run.checkpoint_path.with_name(".last.pt.0badc0de.tmp")  # a write killed midway
    killed.write_bytes(b"half a checkpoint")
    trainer = _Trainer()
    RunDir(tmp_path / "run").restore(trainer, torch.Generator())
    assert trainer.global_step == 20 and not killed.exists()
    assert sorted(p.name for p in run.checkpoint_path.parent.iterdir()) == ["last.pt", "prev.pt"]


@pytest.mark.parametrize("force", [False, True])
def test_a_corrupt_last_checkpoint_falls_back_to_the_previous(tmp_path, force, capsys):
    run = _two_checkpoints(tmp_path / "run")
    data = run.checkpoint_path.read_bytes()
    run.checkpoint_path.write_bytes(data[: len(data) // 2])  # truncated
    trainer = _Trainer()
    with pytest.warns(UserWarning, match=r"last\.pt cannot be loaded.*resuming from .*prev\.pt"):
        RunDir(tmp_path / "run", force=force).restore(trainer, torch.Generator())
    assert trainer.global_step == 10
    assert f"resuming from {run.previous_checkpoint_path} at step 10" in capsys.readouterr().out


def test_no_loadable_checkpoint_names_the_paths_and_the_remedy(tmp_path):
    from torchrl_jepa.experiment import CheckpointError

    run = _two_checkpoints(tmp_path / "run")
    run.checkpoint_path.write_bytes(b"garbage")
    run.previous_checkpoint_path.unlink()
    with pytest.raises(CheckpointError, match=r"last\.pt: .*(.|\n)*resume=false"):
        RunDir(tmp_path / "run").restore(_Trainer(), torch.Generator())
    run.previous_checkpoint_path.write_bytes(b"")
    with pytest.raises(CheckpointError, match=r"prev\.pt: "):
        RunDir(tmp_path / "run").restore(_Trainer(), torch.Generator())
    trainer = _Trainer(5)  # resume=false never reads them
    RunDir(tmp_path / "run", resume=False).restore(trainer, torch.Generator())
    assert trainer.global_step == 5
