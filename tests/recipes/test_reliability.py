"""The recipe refuses what it cannot run correctly, with a message naming the problem, and a
refused run changes nothing: switches and groups checked, damaged run directories and
mismatched caches refused or regenerated, one writer per run directory."""

import hashlib
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
RECIPE = ROOT / "recipes" / "offline_vf_jepa.py"
CONFIG_DIR = str(ROOT / "recipes" / "config")
sys.path.insert(0, str(ROOT / "recipes"))

from torchrl_jepa.experiment import (  # noqa: E402
    CheckpointError,
    RunDir,
    RunDirBusy,
    RunDirConflict,
    dataset_path,
    load_config,
    make_dataset,
    make_models,
    make_trainer,
)
from torchrl_jepa.experiment.resolvers import register_config_resolvers  # noqa: E402

register_config_resolvers()


def _compose(*overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="offline_vf_jepa", overrides=list(overrides))


def _run(overrides):
    import offline_vf_jepa

    return offline_vf_jepa.train_and_evaluate(_compose(*overrides))


def _cli(*overrides, timeout=300, wait=True, **env):
    command = [sys.executable, str(RECIPE), *overrides]
    environ = {**os.environ, "MUJOCO_GL": "egl", "WANDB_MODE": "offline", **env}
    if not wait:
        return subprocess.Popen(command, env=environ, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True, cwd=ROOT)  # fmt: skip
    return subprocess.run(command, env=environ, capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT)  # fmt: skip


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    return tmp_path_factory.mktemp("reliability-data")


@pytest.fixture(scope="module")
def finished(data_root, tmp_path_factory):
    """A finished smoke run (CSV logs, plots) and the overrides that made it."""
    overrides = ["scale=smoke", "logger=csv", "train.threads=1", f"data.root={data_root}",
                 f"run_dir={tmp_path_factory.mktemp('finished') / 'run'}"]  # fmt: skip
    _run(overrides)
    return overrides


def _run_dir(overrides) -> Path:
    return Path(next(o for o in overrides if o.startswith("run_dir=")).split("=", 1)[1])


def _snapshot(path: Path) -> dict[str, str]:
    return {
        str(p.relative_to(path)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(path.rglob("*"))
        if p.is_file()
    }


# ---- 2. a cached dataset of other generation settings is regenerated, saying why


def test_a_cache_of_other_generation_settings_is_regenerated(tmp_path, capsys):
    from torchrl_jepa.generate import generate_dataset

    run = load_config(_compose("scale=smoke", f"data.root={tmp_path}"))
    generate_dataset("wb", dataset_path(run), num_trajectories=2, seed=5, progress=False)
    dataset = make_dataset(run, progress=False)
    out = capsys.readouterr().out
    assert dataset.num_trajectories == 16 and dataset.meta["seed"] == 0
    assert (
        "regenerating" in out and "num_trajectories 2 (want 16)" in out and "seed 5 (want 0)" in out
    )


def test_parallel_runs_wait_for_the_one_generating_their_dataset(tmp_path, capsys):
    """A run whose dataset another live process is writing (it holds ``.NAME.lock``) waits, then
    loads that process's dataset instead of generating (and replacing) its own."""
    import fcntl
    import socket
    import threading

    from torchrl_jepa.generate import generate_dataset

    run = load_config(_compose("scale=smoke", f"data.root={tmp_path}"))
    path = dataset_path(run)
    lock = path.parent / f".{path.name}.lock"
    holder = {"host": socket.gethostname(), "pid": os.getppid(), "since": time.time()}
    fd = os.open(lock, os.O_RDWR | os.O_CREAT)  # another open file: locked as by another process
    fcntl.flock(fd, fcntl.LOCK_EX)
    os.write(fd, json.dumps(holder).encode())  # a live process (this one's parent) holds it
    written = []

    def other_process():  # the holder: writes the dataset, then releases the lock
        time.sleep(1.0)
        d = run.data
        generate_dataset(run.task, path, d.num_trajectories, d.seed, d.length, progress=False)
        written.append((path / "meta.json").stat().st_ino)
        lock.unlink()
        os.close(fd)

    thread = threading.Thread(target=other_process)
    thread.start()
    dataset = make_dataset(run, progress=False)
    thread.join()
    assert f"waiting for another process to finish writing {path}" in capsys.readouterr().out
    assert written == [(path / "meta.json").stat().st_ino]  # the holder's, not rewritten
    assert dataset.num_trajectories == 16 and not lock.exists()


# ---- 3. switches accept true/false only; 4. unknown keys are refused with the nearest valid one


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("force=off", "force must be true or false, got 'off'"),
        ("resume=yes", "resume must be true or false, got 'yes'"),
        ("eval.plots=no", "eval.plots must be true/false, got 'no'"),
        ("+evl.episodes=5", "unknown key 'evl'.*did you mean 'eval'"),
        ("+train.stpes=5", r"train has no key 'stpes'.*did you mean 'steps'"),
        ("+logger.projet=x", r"logger has no key 'projet'.*did you mean 'project'"),
        ("train.optim.lr=inf", "train.optim.lr must be finite, got inf"),
        ("train.optim.weight_decay=-inf", "train.optim.weight_decay must be finite"),
        ("run_dir=", "run_dir must name a directory"),
    ],
)
def test_bad_switches_keys_and_values_are_refused_before_any_work(override, message, tmp_path):
    cfg = _compose("scale=smoke", override, f"data.root={tmp_path / 'data'}")
    with pytest.raises(ValueError, match=message):
        load_config(cfg)
    assert not (tmp_path / "data").exists()


def test_vcreg_with_one_window_per_batch_is_refused_naming_the_key():
    cfg = _compose("scale=smoke", "approach=pred_VCReg", "train.batch_size=1")
    with pytest.raises(ValueError, match=r"train.batch_size must be >= 2 for pred_VCReg"):
        load_config(cfg)


def test_run_dir_switches_are_checked(tmp_path):
    with pytest.raises(ValueError, match="force must be true or false, got 'off'"):
        RunDir(tmp_path / "run", force="off")


# ---- 5. a damaged run directory is refused, not adopted; checkpoints checked against the config


def test_an_unreadable_config_json_is_refused(finished, tmp_path):
    run = _run_dir(finished)
    damaged = tmp_path / "damaged"
    (damaged / "checkpoints").mkdir(parents=True)
    (damaged / "checkpoints" / "last.pt").write_bytes(
        (run / "checkpoints" / "last.pt").read_bytes()
    )
    (damaged / "config.json").write_text((run / "config.json").read_text()[:40])  # truncated
    before = _snapshot(damaged)
    with pytest.raises(RunDirConflict, match=r"config\.json is not readable.*resume=false"):
        RunDir(damaged, config=json.loads((run / "config.full.json").read_text()))
    assert _snapshot(damaged) == before


def _trainer(*overrides):
    run = load_config(_compose("scale=smoke", *overrides))
    return make_trainer(run, make_models(run))


def _save(trainer, path: Path) -> None:
    state = {"trainer": trainer.state_dict(), "sampler_rng": torch.Generator().get_state(),
             "train_seconds": 1.0, "curve": []}  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(state, path)


def test_a_checkpoint_of_other_phase_lengths_is_not_resumed_as_finished(tmp_path):
    short = _trainer("train.steps=2")
    short.phase_index = len(short.phases)  # a finished run of 2 + 2 steps
    run_dir = RunDir(tmp_path / "run")
    _save(short, run_dir.checkpoint_path)
    with pytest.raises(CheckpointError, match=r"last\.pt.*train\.steps 2 \(this run: 4\)"):
        run_dir.restore(_trainer(), torch.Generator())


def test_a_checkpoint_of_another_model_falls_back_to_prev_pt_naming_the_file(tmp_path):
    run_dir = RunDir(tmp_path / "run")
    _save(_trainer("model.latent_dim=32"), run_dir.checkpoint_path)
    good = _trainer()
    good.step_in_phase = 3
    _save(good, run_dir.previous_checkpoint_path)
    trainer = _trainer()
    with pytest.warns(UserWarning, match=r"last\.pt cannot be loaded.*size mismatch.*prev\.pt"):
        run_dir.restore(trainer, torch.Generator())
    assert trainer.global_step == 3
    run_dir.previous_checkpoint_path.unlink()
    with pytest.raises(CheckpointError, match=r"(?s)last\.pt.*size mismatch.*resume=false"):
        run_dir.restore(_trainer(), torch.Generator())


# ---- 6. one writer per run directory


def test_a_second_writer_is_refused_naming_the_holder_until_it_dies(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from torchrl_jepa.experiment import RunDir;"
         f" RunDir({str(tmp_path / 'run')!r}); print('locked', flush=True); time.sleep(600)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunDirBusy, match=rf"in use by process {holder.pid} on"):
            RunDir(tmp_path / "run")
    finally:
        holder.kill()
        holder.wait()
    with pytest.warns(UserWarning, match=rf"stale lock.*process {holder.pid}"):  # killed: stale
        RunDir(tmp_path / "run").release()
    assert not (tmp_path / "run" / ".lock").exists()


def test_a_stale_lock_of_a_dead_process_is_removed_with_a_warning(tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True).stdout.strip()  # fmt: skip
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / ".lock").write_text(json.dumps({"host": os.uname().nodename,
                                                         "pid": int(dead)}))  # fmt: skip
    with pytest.warns(UserWarning, match=rf"stale lock.*process {dead}"):
        run = RunDir(tmp_path / "run")
    run.release()
    assert not (tmp_path / "run" / ".lock").exists()


def test_two_concurrent_runs_on_one_directory_give_one_run_and_one_refusal(data_root, tmp_path):
    make_dataset(load_config(_compose("scale=smoke", f"data.root={data_root}")), progress=False)
    common = ["scale=smoke", "logger=none", "train.threads=1", f"data.root={data_root}",
              f"run_dir={tmp_path / 'run'}"]  # fmt: skip
    first = _cli(*common, "train.steps=40", wait=False)
    deadline = time.monotonic() + 120
    while not (tmp_path / "run" / ".lock").exists():
        assert first.poll() is None and time.monotonic() < deadline, first.communicate()
        time.sleep(0.2)
    second = _cli(*common, "train.steps=40")
    out, err = first.communicate(timeout=300)
    assert first.returncode == 0, err
    assert second.returncode == 2 and "in use by process" in second.stderr, second.stderr
    assert "Traceback" not in second.stderr
    assert (
        json.loads((tmp_path / "run" / "metrics.json").read_text())["budget"]["train_steps"] == 80
    )
    assert not (tmp_path / "run" / ".lock").exists()


# ---- 7. a refused run changes nothing; the tools build a run from its own stored config


def test_a_refused_run_changes_nothing_and_tools_read_the_run_s_own_config(finished):
    from torchrl_jepa.experiment.run import load_run_config

    run = _run_dir(finished)
    before = _snapshot(run)
    result = _cli(*finished, "train.steps=6")
    assert result.returncode == 2, result.stderr
    assert "train.steps: 4 -> 6" in result.stderr and "Traceback" not in result.stderr
    assert _snapshot(run) == before
    assert load_run_config(run).train.steps == 4


def test_expected_errors_show_a_traceback_only_with_hydra_full_error(finished):
    result = _cli(*finished, "train.steps=6", HYDRA_FULL_ERROR="1")
    assert result.returncode != 0 and "Traceback" in result.stderr
    assert "RunDirConflict" in result.stderr


# ---- 8. settings that are not bit-exact: a resume that changes them is warned about


def test_a_resume_with_another_thread_count_warns(tmp_path):
    config = json.loads(json.dumps({"seed": 0, "train": {"threads": 2, "compile": False}}))
    RunDir(tmp_path / "run", config=config).release()
    (tmp_path / "run" / "checkpoints" / "last.pt").write_bytes(b"a checkpoint")
    config["train"]["threads"] = 1
    with pytest.warns(UserWarning, match=r"train\.threads 2 -> 1.*not bit-exact"):
        RunDir(tmp_path / "run", config=config).release()


# ---- weak spots


def test_re_evaluations_keep_every_earlier_result(tmp_path):
    config = {"seed": 0, "planner": {"num_samples": 8}}
    for k, rate in ((8, 0.1), (16, 0.2), (32, 0.3)):
        config["planner"]["num_samples"] = k
        run = RunDir(tmp_path / "run", config=config)
        run.write_metrics({"mpc": {"success_rate": rate}, "budget": {}, "seconds": {}})
        run.checkpoint_path.write_bytes(b"the trained model")
        run.release()
    history = json.loads(run.previous_metrics_path.read_text())
    assert [m["mpc"]["success_rate"] for m in history] == [0.1, 0.2]


def test_re_evaluating_an_interrupted_run_says_training_resumes(tmp_path, capsys):
    config = {"seed": 0, "planner": {"num_samples": 8}}
    RunDir(tmp_path / "run", config=config).release()
    (tmp_path / "run" / "checkpoints" / "last.pt").write_bytes(b"a checkpoint")
    config["planner"]["num_samples"] = 16
    RunDir(tmp_path / "run", config=config).release()
    out = capsys.readouterr().out
    assert "training is kept" not in out and "training resumes from its checkpoint" in out


def test_curve_episodes_do_not_matter_without_curve_steps(tmp_path):
    config = {"seed": 0, "eval": {"curve_steps": [], "curve_episodes": 50}}
    RunDir(tmp_path / "run", config=config).write_metrics({"mpc": {}, "budget": {}, "seconds": {}})
    config["eval"]["curve_episodes"] = 10
    assert RunDir(tmp_path / "run", config=config).finished_metrics() is not None


def test_a_bf16_difference_names_auto_as_the_cause(tmp_path):
    config = {"seed": 0, "train": {"bf16": True, "steps": 4}}
    RunDir(tmp_path / "run", config=config).write_metrics({"mpc": {}, "budget": {}, "seconds": {}})
    config["train"]["bf16"] = False
    with pytest.raises(
        RunDirConflict, match=r"train\.bf16: True -> False.*bf16=auto.*train\.bf16=true"
    ):
        RunDir(tmp_path / "run", config=config)


def test_resume_false_discards_every_file_of_the_earlier_run_and_only_those(finished, tmp_path):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(_run_dir(finished), copy)
    (copy / "metrics.previous.json").write_text("[]")
    (copy / "my-notes.md").write_text("mine")
    RunDir(copy, resume=False, config={"seed": 1}).release()
    left = sorted(str(p.relative_to(copy)) for p in copy.rglob("*") if p.is_file())
    assert left == ["config.full.json", "config.json", "my-notes.md"], left


def test_summary_lists_the_plots_that_exist(finished, capsys):
    result = _cli(*finished, "eval.plots=false")
    assert result.returncode == 0 and "plots/trajectories.png" in result.stdout
    from torchrl_jepa.experiment.report import summary

    metrics = json.loads((_run_dir(finished) / "metrics.json").read_text())
    assert "no plots" in summary(metrics, _run_dir(finished) / "nowhere")


def test_planning_an_empty_batch_gives_an_empty_plan():
    from torchrl_jepa import EuclideanDistance, LatentGoalEnv, MPPIPlanner, Predictor

    env = LatentGoalEnv(Predictor(3, 2, hidden_dims=(8,)), EuclideanDistance(), 3, action_bound=1.0)
    planner = MPPIPlanner(env, num_samples=8, horizon=4, seed=0)
    assert planner.plan(torch.zeros(0, 3), torch.zeros(0, 3)).shape == (0, 4, 2)


def test_every_loss_the_readme_lists_imports_from_the_top_level():
    import torchrl_jepa

    for name in ("InverseDynamicsLoss", "VCRegLoss", "JEPAPredictionLoss", "ValueDistanceLoss"):
        assert hasattr(torchrl_jepa, name) and name in torchrl_jepa.__all__, name


def test_reporting_a_finished_run_changes_nothing_in_its_directory(finished):
    """Not even with settings outside its identity: config.full.json keeps how it was made."""
    run = _run_dir(finished)
    before = _snapshot(run)
    made_with = json.loads((run / "config.full.json").read_text())["train"]["threads"]
    _run([*finished, "train.threads=2", "logger=none"])
    assert _snapshot(run) == before and made_with == 1


# ---- run folders from someone else run no code; nothing of the user's is deleted


class _Payload:
    """Unpickling it runs a shell command (what a crafted checkpoint does)."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def _tool(name: str, *args, capsys=None):
    """Run a tool's ``main`` in this process: ``(exit code, stderr)``."""
    import importlib

    module = importlib.import_module(name.removesuffix(".py"))
    try:
        module.main([str(a) for a in args])
        code = 0
    except SystemExit as err:
        code = err.code if isinstance(err.code, int) else 1
    return code, capsys.readouterr().err


def test_a_crafted_checkpoint_runs_no_code_in_the_recipe_nor_the_tools(finished, tmp_path, capsys):
    import shutil

    copy, marker = tmp_path / "run", tmp_path / "PWNED"
    shutil.copytree(_run_dir(finished), copy)
    (copy / "metrics.json").unlink()  # an unfinished run: the recipe resumes from last.pt
    (copy / "checkpoints" / "prev.pt").unlink(missing_ok=True)
    torch.save({"trainer": _Payload(marker), "sampler_rng": torch.zeros(1)},
               copy / "checkpoints" / "last.pt")  # fmt: skip
    overrides = [o for o in finished if not o.startswith("run_dir=")] + [f"run_dir={copy}"]
    result = _cli(*overrides)
    assert result.returncode == 2 and not marker.exists(), result.stderr[-800:]
    assert "holds objects other than tensors" in result.stderr
    assert "Traceback" not in result.stderr
    capsys.readouterr()
    for tool in ("probe_latents.py", "diagnose_planning.py"):
        code, err = _tool(tool, copy, capsys=capsys)
        assert code == 2 and not marker.exists(), (tool, err[-800:])
        assert err.startswith("error: ") and "holds objects other than" in err


def test_the_tools_end_a_damaged_or_foreign_run_folder_in_one_line(tmp_path, capsys):
    bare = tmp_path / "bare"
    bare.mkdir()
    truncated = tmp_path / "truncated"
    truncated.mkdir()
    (truncated / "config.full.json").write_text('{"task": {"name": "wb"')
    for tool in ("probe_latents.py", "diagnose_planning.py"):
        for folder, why in ((bare, "no config.full.json"), (truncated, "is not readable")):
            code, err = _tool(tool, folder, capsys=capsys)
            assert code == 2 and err.startswith("error: ") and why in err, (tool, err[-600:])
            assert len(err.splitlines()) == 1


def test_the_tools_never_write_a_dataset(finished, tmp_path, capsys):
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(_run_dir(finished), copy)
    elsewhere = tmp_path / "somewhere"
    code, err = _tool("probe_latents.py", copy, "--data-root", elsewhere, capsys=capsys)
    assert code == 2 and "missing" in err, err[-600:]
    assert not elsewhere.exists(), "nothing generated, not even a folder"


def test_resume_false_removes_only_the_files_the_run_wrote_and_says_which(finished, tmp_path,
                                                                          capsys):  # fmt: skip
    import shutil

    copy = tmp_path / "run"
    shutil.copytree(_run_dir(finished), copy)
    mine = {
        "stdout.log": "the output of this very command",
        "logs/notes.log": "mine",
        "hydra/my-overrides.yaml": "a: 1",
        "plots/my-figure.png": "png",
        "analysis/table.csv": "a,b",
    }
    for name, text in mine.items():
        (copy / name).parent.mkdir(parents=True, exist_ok=True)
        (copy / name).write_text(text)
    wrote = json.loads((copy / "run-files.json").read_text())
    assert any(f.startswith("logs/") for f in wrote), "the CSV logger's files are recorded"
    RunDir(copy, resume=False, config={"seed": 1}).release()
    out = capsys.readouterr().out
    assert "discarded the earlier run" in out and "metrics.json" in out and "nothing else" in out
    assert "logs/ (" in out and "checkpoints/ (" in out
    for name, text in mine.items():
        assert (copy / name).read_text() == text, name
    assert not (copy / "metrics.json").exists() and not (copy / "checkpoints" / "last.pt").exists()
    assert not any((copy / f).exists() for f in wrote), "every recorded file went"


def test_resume_false_in_a_folder_holding_no_run_touches_nothing(tmp_path, capsys):
    folder = tmp_path / "not-a-run"
    files = ["logs/a.csv", "plots/trajectories.png", "b.log", "hydra/config.yaml", "wandb/x"]
    for name in files:
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text("keep")
    RunDir(folder, resume=False, config={"seed": 1}).release()
    assert "discarded" not in capsys.readouterr().out
    assert all((folder / name).read_text() == "keep" for name in files)


def test_run_files_json_cannot_point_resume_false_outside_the_run(finished, tmp_path):
    import shutil

    copy, outside = tmp_path / "run", tmp_path / "precious.txt"
    outside.write_text("keep")
    shutil.copytree(_run_dir(finished), copy)
    (copy / "run-files.json").write_text(json.dumps(["../precious.txt", str(outside)]))
    RunDir(copy, resume=False, config={"seed": 1}).release()
    assert outside.read_text() == "keep"


def test_an_evaluation_change_without_checkpoints_refuses_to_retrain(tmp_path):
    config = {"seed": 0, "planner": {"num_samples": 8}}
    RunDir(tmp_path / "run", config=config).write_metrics({"mpc": {}, "budget": {}, "seconds": {}})
    config["planner"]["num_samples"] = 16
    with pytest.raises(RunDirConflict, match="checkpoints are gone.*resume=false"):
        RunDir(tmp_path / "run", config=config)
    assert (tmp_path / "run" / "metrics.json").exists(), "the finished run is left as it was"


@pytest.mark.parametrize("damage", ["missing", "empty", "{}"])
def test_a_lost_config_json_is_replaced_by_config_full_json(tmp_path, damage):
    config = {"seed": 0, "train": {"steps": 4}}
    run = RunDir(tmp_path / "run", config=config)
    run.checkpoint_path.write_bytes(b"a checkpoint")
    run.release()
    if damage == "missing":
        run.config_path.unlink()
    else:
        run.config_path.write_text("" if damage == "empty" else damage)
    with pytest.raises(RunDirConflict, match=r"train\.steps: 4 -> 8"):
        RunDir(tmp_path / "run", config={"seed": 0, "train": {"steps": 8}})


def test_a_damaged_metrics_previous_json_is_kept_aside(tmp_path):
    config = {"seed": 0, "planner": {"num_samples": 8}}
    run = RunDir(tmp_path / "run", config=config)
    run.write_metrics({"mpc": {"success_rate": 0.1}, "budget": {}, "seconds": {}})
    run.checkpoint_path.write_bytes(b"a checkpoint")
    run.previous_metrics_path.write_text('[{"mpc": ')
    run.release()
    config["planner"]["num_samples"] = 16
    with pytest.warns(UserWarning, match="damaged.*kept as metrics.previous.damaged"):
        RunDir(tmp_path / "run", config=config).release()
    (aside,) = (tmp_path / "run").glob("metrics.previous.damaged-*.json")
    assert aside.read_text() == '[{"mpc": '


def test_a_truncated_metrics_json_with_an_evaluation_change_re_evaluates(tmp_path, capsys):
    config = {"seed": 0, "planner": {"num_samples": 8}}
    run = RunDir(tmp_path / "run", config=config)
    run.checkpoint_path.write_bytes(b"a checkpoint")
    run.metrics_path.write_text('{"mpc": {"succ')
    run.release()
    config["planner"]["num_samples"] = 16
    again = RunDir(tmp_path / "run", config=config)
    assert again.finished_metrics() is None and "unreadable" in capsys.readouterr().out


@pytest.mark.parametrize("key", ["seed", "eval.seed", "data.seed"])
def test_a_seed_beyond_64_bits_is_refused_by_name(key):
    from torchrl_jepa.experiment import ConfigError, load_config

    with pytest.raises(ConfigError, match=rf"^{key.replace('.', '[.]')} must lie in \[0, "):
        load_config(_compose("scale=smoke", f"{key}={2**64}"))


def test_run_dir_that_is_a_file_or_unwritable_is_one_line_and_leaves_nothing(tmp_path):
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    result = _cli("scale=smoke", f"run_dir={a_file}", "logger=none")
    assert result.returncode == 2 and "is a file, not a folder" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr
    refused = tmp_path / "new-run"
    result = _cli("scale=smoke", f"run_dir={refused}", "planner.num_samples=0", "logger=none")
    assert result.returncode == 2 and "planner.num_samples" in result.stderr
    assert not refused.exists(), "a refused setting leaves no folder behind"


def test_a_damaged_meta_json_is_refused_before_the_run_folder_is_claimed(finished, tmp_path):
    import shutil

    source = dataset_path(load_config(_compose(*finished)))
    root = tmp_path / "data"
    copy = root / source.name
    shutil.copytree(source, copy)
    meta = json.loads((copy / "meta.json").read_text())
    (copy / "meta.json").write_text(json.dumps({**meta, "num_trajectories": None}))
    overrides = [o for o in finished if not o.startswith(("run_dir=", "data.root="))]
    run_dir = tmp_path / "run"
    result = _cli(*overrides, f"data.root={root}", f"run_dir={run_dir}")
    assert result.returncode == 2 and "'num_trajectories' as None, not a count" in result.stderr
    assert "Traceback" not in result.stderr and not run_dir.exists()
