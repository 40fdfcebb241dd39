"""The main recipe end to end at smoke scale, resume after SIGKILL, and config validation."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "offline_vf_jepa.py"
CONFIG_DIR = str(ROOT / "recipes" / "config")
sys.path.insert(0, str(ROOT / "recipes"))

from code_record import same_checkout  # noqa: E402

from torchrl_jepa.approaches import APPROACHES, get_approach  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def _compose(*overrides):
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()  # ${task_attr:...}, also when no recipe was imported yet
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="offline_vf_jepa", overrides=list(overrides))


def _run_in_process(overrides):
    import offline_vf_jepa

    return offline_vf_jepa.train_and_evaluate(_compose(*overrides))


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return tmp_path_factory.mktemp("recipe-data")


def _check_outputs(run_dir: Path, approach: str, task: str):
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["approach"] == approach and metrics["task"] == task
    mpc = metrics["mpc"]
    assert mpc["episodes"] == 2 and 0.0 <= mpc["success_rate"] <= 1.0
    assert mpc["success_ci95_low"] <= mpc["success_rate"] <= mpc["success_ci95_high"]
    assert mpc["mean_final_distance"] >= 0 and 0.0 <= mpc["random_policy_success_rate"] <= 1.0
    plots = ["trajectories", "training_curves"]
    if task == "maze":  # no ground-truth distances: no value-quality metric, no landscape
        assert metrics["value_quality"] == {}
    else:
        plots.append("value_landscape")
        assert set(metrics["value_quality"]) >= {
            "spearman",
            "pearson",
            "spearman_cross",
            "pearson_cross",
        }
    probe = metrics["latent_probe"]  # the layout is probed only where it varies
    assert set(probe) == {"num_frames", "position_r2"} | (
        {"layout_r2"} if metrics["layout"] in ("random", "validation") else set()
    )
    assert all(v <= 1.0 for k, v in probe.items() if k.endswith("_r2"))
    predicted = metrics["prediction_quality"]  # the predictor without planning, Wall only
    if task == "maze":
        assert predicted == {}
    else:
        assert (predicted["problems"], predicted["candidates"]) == (2, 16)
        assert predicted["actions"].startswith("gaussian std")  # the planner's candidates
        for split in ("train", "eval"):
            assert len(predicted[split]["error"]) == predicted["horizon"]
            assert 0 <= predicted[split]["choice_rank"] <= 1
    seconds = metrics["seconds"]
    assert set(seconds) >= {"data", "train", "eval", "value_quality", "prediction_quality", "plots"}
    machine = metrics["machine"]  # where the times were measured
    assert set(machine) == {"device", "cpu", "isa", "cores", "torch"} and machine["cores"] >= 1
    assert machine["device"].startswith("cpu (") and machine["isa"] in {
        "AMX",
        "AVX-512 BF16",
        "AVX-512",
        "AVX2",
        "other",
    }
    assert same_checkout(metrics["code"])  # which code computed it
    a = get_approach(approach)  # the one-off encoding of a frozen-encoder phase, in train (at
    if a.sep or a.two_level:  # P = E: Sep's predictor phase, two_level's map phase)
        assert 0 < seconds["train_encode_latents"] <= seconds["train"]
    else:
        assert "train_encode_latents" not in seconds
    for name in plots:
        assert (run_dir / "plots" / f"{name}.png").read_bytes()[:8] == PNG
    assert (run_dir / "checkpoints" / "last.pt").stat().st_size > 0
    assert (run_dir / "logs").is_dir()


@pytest.mark.parametrize("task", ["ws", "wb"])
@pytest.mark.parametrize("approach", list(APPROACHES))
def test_every_approach_runs_end_to_end_at_smoke_scale(approach, task, data_root, tmp_path):
    run_dir = tmp_path / "run"
    metrics = _run_in_process(
        [
            f"task={task}",
            f"approach={approach}",
            "scale=smoke",
            "logger=csv",
            f"run_dir={run_dir}",
            f"data.root={data_root}",
        ]
    )
    assert metrics["budget"]["train_steps"] == (8 if APPROACHES[approach].sep else 4)
    _check_outputs(run_dir, approach, task)


def test_the_generalize_experiment_runs_end_to_end_at_smoke_scale(data_root, tmp_path):
    """``+experiment=generalize`` (issue #38's recipe): the spatial model with goals from the
    state's own layout only, on the validation split of the Wall layouts."""
    approach, run_dir = "VF", tmp_path / "run"
    overrides = ["+experiment=generalize", "task=wb", "task.layout=validation",
                 f"approach={approach}", "scale=smoke", "logger=csv", f"run_dir={run_dir}",
                 f"data.root={data_root}"]  # fmt: skip
    config = json.loads(json.dumps(dict(_compose(*overrides)["train"]["loss"]["value"])))
    assert (config["goals"], config["num_random_goals"]) == ("trajectory", 0)
    assert config["random_goals"] == "layout"  # every goal is of the state's layout
    _run_in_process(overrides)
    stored = json.loads((run_dir / "config.json").read_text())
    assert stored["model.kind"] == "spatial" and stored["model.map_size"] == 8
    _check_outputs(run_dir, approach, "wb")


def test_the_generalize_wall_experiment_is_generalize_with_the_layout_channels():
    """``+experiment=generalize_wall``: everything of ``generalize`` plus the Wall's layout
    channels on the map; the Maze, whose frame has no layout channel, is refused."""
    from omegaconf import OmegaConf

    from torchrl_jepa.experiment import load_config
    from torchrl_jepa.experiment.config import ConfigError

    base = OmegaConf.to_container(_compose("+experiment=generalize", "task=wb", "scale=smoke"))
    wall = OmegaConf.to_container(_compose("+experiment=generalize_wall", "task=wb", "scale=smoke"))
    assert wall["model"].pop("spatial_layout_grid") == 4
    assert base["model"].pop("spatial_layout_grid") == 0 and wall == base
    assert load_config(_compose("+experiment=generalize_wall", "task=wb")).model.latent_size == (
        32 * 8 * 8
    )
    with pytest.raises(ConfigError, match="task 'maze' has none"):
        load_config(_compose("+experiment=generalize_wall", "task=maze"))


def test_two_level_runs_end_to_end_at_smoke_scale(data_root, tmp_path):
    """approach=two_level: at P = E three phases (joint, planning, map: on both encoders'
    cached latents), planning cost through h."""
    run_dir = tmp_path / "run"
    metrics = _run_in_process(
        [
            "task=ws",
            "approach=two_level",
            "scale=smoke",
            "logger=csv",
            f"run_dir={run_dir}",
            f"data.root={data_root}",
        ]
    )
    assert metrics["budget"]["train_steps"] == 12
    assert {"loss_map", "map/map_r2"} <= set(metrics["final_train"])
    _check_outputs(run_dir, "two_level", "ws")


@pytest.mark.parametrize("approach", ["VF_quasi", "pred_VCReg"])
def test_maze_runs_end_to_end_at_smoke_scale(approach, data_root, tmp_path):
    """task=maze: 3-channel frames + velocity input, unseen evaluation layouts."""
    run_dir = tmp_path / "run"
    metrics = _run_in_process(
        [
            "task=maze",
            f"approach={approach}",
            "scale=smoke",
            "logger=csv",
            f"run_dir={run_dir}",
            f"data.root={data_root}",
            "data.length=16",
            "data.workers=0",
        ]
    )
    _check_outputs(run_dir, approach, "maze")
    config = metrics["config"]
    from torchrl_jepa.tasks import task_from_config

    task = task_from_config(config["task"])
    assert task.in_channels == 3 and task.proprio_dim == 2
    assert config["train"]["loss"]["vcreg"]["over"] == "batch_time"
    assert config["planner"]["preset"] == "maze"
    if approach == "pred_VCReg":  # the attribution ladder runs on a Maze run (Maze oracles)
        import diagnose_planning

        diagnose_planning.main([str(run_dir), "--grid-step", "0.5", "--no-fp32"])
        rows = json.loads((run_dir / "diagnosis" / "ladder.json").read_text())["rows"]
        assert [r["row"][:3] for r in rows] == ["(a)", "(b)", "(c)", "(d)"]
        assert all(0 <= r["success"] <= 1 and r["episodes"] == 2 for r in rows)
        error = rows[2]["table_error"]  # a 0.5 grid: exact at its points, close between
        assert error["mean_abs_error"] < 0.25 * error["mean_distance"]
        report = (run_dir / "diagnosis" / "ladder.md").read_text()
        assert "final distance (cell units)" in report and "grid 0.5 cell units" in report


def test_finished_run_is_reported_not_redone(data_root, tmp_path, capsys):
    overrides = [
        "scale=smoke",
        "logger=none",
        f"run_dir={tmp_path / 'run'}",
        f"data.root={data_root}",
    ]
    first = _run_in_process(overrides)
    mtime = (tmp_path / "run" / "metrics.json").stat().st_mtime_ns
    second = _run_in_process(overrides)
    assert second["mpc"] == first["mpc"]
    assert (tmp_path / "run" / "metrics.json").stat().st_mtime_ns == mtime
    assert "finished run found" in capsys.readouterr().out


def test_a_run_directory_of_another_configuration_is_refused(data_root, tmp_path, capsys):
    """After a finished run, changed settings (train.steps) are refused with the differing keys
    before any work; settings that cannot change results (logger, threads) are not; changed
    evaluation settings re-evaluate; resume=false starts over with the new settings."""
    from torchrl_jepa.experiment import RunDirConflict

    base = ["scale=smoke", f"run_dir={tmp_path / 'run'}", f"data.root={data_root}"]
    first = _run_in_process([*base, "logger=none"])
    stored = json.loads((tmp_path / "run" / "config.json").read_text())
    assert isinstance(stored["train.bf16"], bool), "bf16=auto is stored as what it resolved to"
    assert "logger.backend" not in stored and "train.threads" not in stored
    with pytest.raises(RunDirConflict, match=r"train\.steps: 4 -> 6(.|\n)*resume=false"):
        _run_in_process([*base, "logger=none", "train.steps=6"])
    same = _run_in_process([*base, "logger=csv", "train.threads=1", "eval.plots=false"])
    assert same["mpc"] == first["mpc"] and "finished run found" in capsys.readouterr().out
    # evaluation settings only: the trained model is evaluated again, not retrained
    wider = _run_in_process([*base, "logger=none", "planner.num_samples=32"])
    out = capsys.readouterr().out
    assert "re-evaluating" in out and "planner.num_samples: 16 -> 32" in out
    assert "resuming from" in out and "at step 8/8" in out
    assert wider["budget"]["planner"].startswith("K=32") and wider["budget"]["train_steps"] == 8
    assert wider["seconds"]["train"] == pytest.approx(first["seconds"]["train"], abs=1.0)
    assert (tmp_path / "run" / "metrics.previous.json").exists()
    unmeasured = _run_in_process([*base, "logger=none", "planner.num_samples=32",
                                  "eval.prediction_problems=0"])  # fmt: skip
    assert "eval.prediction_problems: 2 -> 0" in capsys.readouterr().out
    assert unmeasured["prediction_quality"] == {} and wider["prediction_quality"]["eval"]
    assert unmeasured["mpc"]["success_rate"] == wider["mpc"]["success_rate"]
    redone = _run_in_process([*base, "logger=none", "train.steps=6", "resume=false"])
    assert redone["budget"]["train_steps"] == 12 and first["budget"]["train_steps"] == 8
    assert "discarded the earlier run" in capsys.readouterr().out
    assert _run_in_process([*base, "logger=none", "train.steps=6"])["mpc"] == redone["mpc"]


def test_wandb_offline_logger(data_root, tmp_path):
    run_dir = tmp_path / "run"
    _run_in_process(
        [
            "scale=smoke",
            "logger=wandb",
            f"run_dir={run_dir}",
            f"data.root={data_root}",
            "eval.plots=false",
        ]
    )
    assert list(run_dir.glob("wandb/offline-run-*")), (
        "an offline wandb run is written in the run directory"
    )


@pytest.mark.slow
def test_resume_after_sigkill_matches_an_uninterrupted_run(data_root, tmp_path):
    common = [
        sys.executable,
        str(RECIPE),
        "scale=smoke",
        "approach=VF_pred",
        "logger=csv",
        f"data.root={data_root}",
        "train.steps=30",
        "train.checkpoint_every=5",
        "eval.plots=false",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    reference = tmp_path / "reference"
    subprocess.run(
        [*common, f"run_dir={reference}"], check=True, env=env, capture_output=True, timeout=600
    )

    killed = tmp_path / "killed"
    proc = subprocess.Popen(
        [*common, f"run_dir={killed}"], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT
    )
    ckpt = killed / "checkpoints" / "last.pt"
    deadline = time.time() + 300
    while not ckpt.exists() and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (killed / "metrics.json").exists(), "the run was killed before finishing"
    resumed = subprocess.run(
        [*common, f"run_dir={killed}"],
        check=True,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert "resuming from" in resumed.stdout
    a = json.loads((reference / "metrics.json").read_text())
    b = json.loads((killed / "metrics.json").read_text())
    assert a["final_train"] == b["final_train"]
    untimed = lambda m: {k: v for k, v in m.items() if k != "plan_seconds_per_step"}  # noqa: E731
    assert untimed(a["mpc"]) == untimed(b["mpc"]) and a["value_quality"] == b["value_quality"]
    assert b["budget"]["train_steps"] == 30 and len(b["final_train"]) > 0  # VF_pred is joint
    assert a["latent_probe"] == b["latent_probe"]

    # recipes/probe_latents.py recomputes a run's probe from its overrides and checkpoint
    import probe_latents

    assert probe_latents.probe_run(reference) == pytest.approx(a["latent_probe"])


@pytest.mark.parametrize("approach", ["VF_quasi", "pred_VCReg"])
def test_training_length_curve(approach, data_root, tmp_path):
    """Curve points at the asked steps of each phase; evaluating them does not change training."""
    common = [
        "scale=smoke",
        f"approach={approach}",
        "logger=none",
        f"data.root={data_root}",
        "eval.plots=true",
        "train.steps=4",
    ]
    with_curve = _run_in_process(
        [*common, "eval.curve_steps=[1,3]", "eval.curve_episodes=2", f"run_dir={tmp_path / 'a'}"]
    )
    without = _run_in_process([*common, f"run_dir={tmp_path / 'b'}"])
    curve = with_curve["curve"]
    sep = approach == "VF_quasi"
    phases = ["encoder", "encoder", "predictor", "predictor"] if sep else ["joint", "joint"]
    assert [p["phase"] for p in curve[:-1]] == phases
    assert [p["step"] for p in curve[:-1]] == [1, 3] * (2 if sep else 1)
    assert curve[-1]["final"] and curve[-1]["step"] == 4
    for point in curve[:-1]:
        assert ("mpc" in point) == (point["phase"] != "encoder")
        assert -1.0 <= point["value_quality"]["spearman"] <= 1.0
        if "mpc" in point:
            assert point["mpc"]["episodes"] == 2
    assert with_curve["final_train"] == without["final_train"]
    assert with_curve["value_quality"] == without["value_quality"]
    assert (tmp_path / "a" / "plots" / "training_length_curve.png").read_bytes()[:8] == PNG
    assert "curve" in with_curve["seconds"] and "curve" not in without["seconds"]


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("train.steps=-3", "train.steps must be >= 0, got -3"),
        (
            "train.loss.value.expectile=1.2",
            r"train.loss.value.expectile must lie in \(0, 1\), got 1.2",
        ),
        ("train.loss.value.gamma=0", r"train.loss.value.gamma must lie in \(0, 1\), got 0"),
        ("model.encoder=huge", "model.encoder must be one of .*got 'huge'"),
        ("planner.num_samples=0", "planner.num_samples must be >= 1, got 0"),
        ("eval.chunk=0", "eval.chunk must be >= 1, got 0"),
        ("train.optim.schedule=linear", "train.optim.schedule must be one of"),
        ("task.layout=sometimes", "task.layout must be one of"),
        ("eval.episodes=0", "eval.episodes must be >= 1, got 0"),
        ("eval.curve_steps=[2,0]", r"eval.curve_steps must be positive integers, got \[0\]"),
        ("eval.curve_steps=[2,99]", r"eval.curve_steps \[99\] lie beyond training .* 4 steps"),
        ("model.kind=round", "model.kind must be one of"),
        ("task.layout=validations", "task.layout must be one of"),
        ("eval.prediction_problems=-1", "eval.prediction_problems must be >= 0, got -1"),
    ],
)
def test_bad_config_values_fail_before_any_work(override, message, tmp_path):
    from torchrl_jepa.experiment import load_config

    cfg = _compose("scale=smoke", override, f"run_dir={tmp_path}", f"data.root={tmp_path / 'data'}")
    with pytest.raises(ValueError, match=message):
        load_config(cfg)
    assert not (tmp_path / "data").exists()


def test_unknown_approach_or_task_and_wrong_dataset_fail_clearly(data_root, tmp_path):
    for override, message in (("approach=VFquasi", "approach"), ("task=maze9", "task")):
        result = subprocess.run(
            [sys.executable, str(RECIPE), override, f"run_dir={tmp_path}/x"],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert (
            result.returncode != 0
            and message in result.stderr
            and "Available options" in result.stderr
        )
    # a cached dataset of the wrong task
    from torchrl_jepa.experiment import dataset_path, load_config, make_dataset

    cfg = load_config(_compose("scale=smoke", "task=ws", f"data.root={tmp_path}"))
    wb_cfg = load_config(_compose("scale=smoke", "task=wb", f"data.root={tmp_path}"))
    make_dataset(wb_cfg, progress=False)
    dataset_path(wb_cfg).rename(dataset_path(cfg))
    with pytest.raises(ValueError, match="is of task 'wb' with layout mode 'fixed'.*asks for 'ws'"):
        make_dataset(cfg, progress=False)
