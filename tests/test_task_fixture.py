"""Adding a task is one folder and one registration: a point mass on an open square (not a Wall
variant; tests/tasks_fixture/open_square.py) goes through the recipe at smoke scale, the table
driver (its dry run, then the table rendered from the finished run) and the planning ladder,
with nothing of the library, the recipes or their yaml changed for it."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = str(ROOT / "recipes" / "config")
SCRIPT = ROOT / "recipes" / "reproduce_table.py"
sys.path.insert(0, str(ROOT / "recipes"))

from tasks_fixture import open_square as fixture  # noqa: E402

from torchrl_jepa.experiment.resolvers import register_config_resolvers  # noqa: E402
from torchrl_jepa.experiment.table import run_dir_for  # noqa: E402
from torchrl_jepa.tasks import get_task  # noqa: E402

NAME = fixture.NAME


@pytest.fixture(scope="module")
def open_square():
    fixture.register()  # the task, and `task=open_square` of the recipe (no yaml for it)
    register_config_resolvers()
    yield get_task(NAME)
    fixture.unregister()  # the other tests see the library's tasks and presets only


@pytest.fixture(scope="module")
def finished_run(open_square, tmp_path_factory):
    """One smoke run of the recipe, where the table driver looks for it."""
    import offline_vf_jepa

    tmp = tmp_path_factory.mktemp("open_square")
    run_dir = run_dir_for(tmp / "outputs", NAME, "VF_quasi", "smoke", 0)
    overrides = [f"task={NAME}", "approach=VF_quasi", "scale=smoke", "seed=0",
                 "eval.curve_steps=[]", "logger=none", "train.threads=1", f"run_dir={run_dir}",
                 f"data.root={tmp / 'data'}"]  # fmt: skip
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        cfg = compose("offline_vf_jepa", overrides=overrides)
    offline_vf_jepa.train_and_evaluate(cfg)
    return tmp, run_dir


def test_the_recipe_runs_the_task(finished_run):
    _, run_dir = finished_run
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["task"] == NAME and metrics["mpc"]["episodes"] == 2
    assert set(metrics["value_quality"]) >= {"spearman", "pearson"}  # the task's own metric
    assert (run_dir / "plots" / "trajectories.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_scale_that_reads_the_task_s_budget_composes(open_square):
    from torchrl_jepa.experiment import load_config

    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        run = load_config(compose("offline_vf_jepa", overrides=[f"task={NAME}", "scale=paper"]))
    assert (run.eval.episodes, run.eval.replan_every) == (20, 2)  # OpenSquareTask.eval_budgets


def _table(argv):
    """``recipes/reproduce_table.py ARGV`` in a fresh interpreter that registered the task first
    (as a user's launch script would)."""
    code = (
        f"import runpy, sys; sys.path.insert(0, {str(ROOT / 'tests')!r});"
        " from tasks_fixture import open_square; open_square.register();"
        f" sys.argv = {[str(SCRIPT), *argv]!r}; runpy.run_path(sys.argv[0], run_name='__main__')"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_the_table_driver_plans_and_tables_the_task(finished_run):
    tmp, _ = finished_run
    common = [f"tasks=[{NAME}]", "approaches=[VF_quasi]", "scale=smoke", "logger=none",
              f"outputs={tmp / 'outputs'}", f"results={tmp / 'results'}", "extra_columns=null",
              "variants=null", "ladders=null", f'extra=["data.root={tmp / "data"}"]']  # fmt: skip
    out = _table([*common, "seeds=2", "dry_run=true"])
    assert "2 jobs, 1 finished, 1 to run" in out, out
    assert f"to run: task={NAME} approach=VF_quasi seed=1" in out
    assert f"task={NAME} approach=VF_quasi seed=1" in out.split("offline_vf_jepa.py -m", 1)[1]
    _table([*common, "seeds=1", "render_only=true"])
    table = (tmp / "results" / "table2.md").read_text()
    row = next(line for line in table.splitlines() if line.startswith("| VF_quasi |"))
    assert "not run" not in row and "Spearman" in row, row
    assert NAME.upper() in table  # the column's label


def test_the_ladder_diagnoses_the_task(finished_run):
    import diagnose_planning

    tmp, run_dir = finished_run
    rows, units = diagnose_planning.ladder(run_dir, 4, [], None, False, tmp / "data")
    assert units == "px" and [r["row"][:3] for r in rows] == ["(a)", "(b)", "(c)", "(d)"]
    assert rows[0]["success"] > 0, rows  # true dynamics + the straight line (4 episodes)
    out = diagnose_planning.write_report(run_dir, rows, units)
    assert (out / "ladder.md").read_text().count("| (") == 4
