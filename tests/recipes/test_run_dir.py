"""RunDir: which metrics.json counts as a finished run."""

import json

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
