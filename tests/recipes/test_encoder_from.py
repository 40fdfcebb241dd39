"""``train.encoder_from``: a Sep run that starts from a finished run's encoder phase. Refused
where the encoder phase would differ (naming the keys); with the same settings the predictor
ends bit for bit as the source's, on a dataset and on a stream; it resumes from its own
checkpoint, and once checkpointed needs its source no more."""

import shutil
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import ConfigError, load_config, make_models, make_trainer
from torchrl_jepa.experiment.config import stored_config
from torchrl_jepa.experiment.encoder_source import open_encoder_source
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.experiment.run import load_checkpoint

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

COMMON = ("scale=smoke", "approach=VF", "logger=none", "eval.plots=false", "device=cpu")
STREAM = ("data.source=stream", "data.stream_capacity=16", "data.stream_refresh=8",
          "data.stream_refresh_every=2")  # fmt: skip
E, P = 4, 4  # scale=smoke: train.steps, and predictor_steps null (P = E)


def _compose(*overrides):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        return compose(config_name="offline_vf_jepa", overrides=[*COMMON, *overrides])


def _run(run_dir: Path, data_root: Path, *overrides) -> dict:
    import offline_vf_jepa

    cfg = _compose(f"run_dir={run_dir}", f"data.root={data_root}", *overrides)
    return offline_vf_jepa.train_and_evaluate(cfg)


def _trainer_state(run_dir: Path) -> dict:
    return load_checkpoint(run_dir / "checkpoints" / "last.pt")["trainer"]


def _equal(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def _untimed(mpc: dict) -> dict:
    return {k: v for k, v in mpc.items() if k != "plan_seconds_per_step"}


@pytest.fixture(scope="module")
def root(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("encoder-from")


@pytest.fixture(scope="module")
def source(root) -> tuple[Path, dict]:
    """A full smoke run of VF (E + P steps): its directory and metrics."""
    return root / "A", _run(root / "A", root / "data")


def _open(source_dir: Path, tmp_path: Path, *overrides):
    cfg = _compose(f"run_dir={tmp_path / 'B'}", f"train.encoder_from={source_dir}", *overrides)
    run = load_config(cfg)
    return open_encoder_source(run, stored_config(cfg, run))


@pytest.mark.parametrize(
    ("approach", "message"),
    [("VF_pred", "only Sep approaches have: the joint approach VF_pred"),
     ("pred_VCReg", "only Sep approaches have"),
     ("two_level", "the two-level approach two_level has not")],
)  # fmt: skip
def test_refused_for_approaches_without_a_separate_encoder_phase(approach, message):
    with pytest.raises(ConfigError, match=message):
        load_config(_compose(f"approach={approach}", "train.encoder_from=somewhere"))


def test_a_source_that_is_no_finished_run_is_refused_before_any_work(source, tmp_path):
    source_dir, _ = source
    with pytest.raises(ConfigError, match="is not a run directory .no such folder."):
        _run(tmp_path / "B", tmp_path / "data", f"train.encoder_from={tmp_path / 'none'}")
    assert not (tmp_path / "B").exists() and not (tmp_path / "data").exists()
    with pytest.raises(ConfigError, match="this run's own run_dir"):
        _open(tmp_path / "B", tmp_path)
    unfinished = tmp_path / "unfinished"  # the source's config, no checkpoint, then one of step 6
    (unfinished / "checkpoints").mkdir(parents=True)
    shutil.copy(source_dir / "config.full.json", unfinished)
    with pytest.raises(ConfigError, match="last.pt is missing: the source has not finished"):
        _open(unfinished, tmp_path)
    shutil.copy(source_dir / "checkpoints" / "prev.pt", unfinished / "checkpoints" / "last.pt")
    with pytest.raises(ConfigError, match=r"not a finished training \(step 6 of 8\)"):
        _open(unfinished, tmp_path)


@pytest.mark.parametrize(
    ("override", "difference"),
    [("train.steps=6", "train.steps: 4 -> 6"), ("seed=1", "seed: 0 -> 1"),
     ("train.loss.value.expectile=0.5", "train.loss.value.expectile: 0.8 -> 0.5"),
     ("data.num_trajectories=20", "data.num_trajectories: 16 -> 20")],
)  # fmt: skip
def test_a_source_of_other_encoder_settings_is_refused_naming_the_keys(
    source, tmp_path, override, difference
):
    with pytest.raises(ConfigError, match="its encoder phase is not this run's") as err:
        _open(source[0], tmp_path, override)
    assert difference in str(err.value)


def test_predictor_planning_and_evaluation_settings_may_differ(source, tmp_path):
    opened = _open(source[0], tmp_path, "train.loss.prediction.distance_coeff=1.0",
                   "train.predictor_steps=6", "model.predictor_hidden=[32]",
                   "planner.num_samples=8", "eval.episodes=3", "task.episode_length=30",
                   "train.threads=1")  # fmt: skip
    assert opened.path == source[0] and opened.encoder_steps == E


def test_the_predictor_phase_repeats_the_source_s_bit_for_bit_and_resumes(source, root, capfd):
    source_dir, a = source
    b = _run(root / "B", root / "data", f"train.encoder_from={source_dir}")
    assert f"starting at step {E}/{E + P}" in capfd.readouterr().out
    sa, sb = _trainer_state(source_dir), _trainer_state(root / "B")
    assert _equal(sa["encoder"], sb["encoder"]) and _equal(sa["distance"], sb["distance"])
    assert _equal(sa["predictor"], sb["predictor"]), "the same predictor phase, the same windows"
    assert [m["step"] for m in sb["history"]] == list(range(E, E + P))  # its own steps only
    assert b["final_train"] == a["final_train"] and _untimed(b["mpc"]) == _untimed(a["mpc"])
    assert b["value_quality"] == a["value_quality"] and b["latent_probe"] == a["latent_probe"]
    assert b["budget"]["updates"] == {"encoder": E, "predictor": P}
    assert b["budget"]["encoder_from"] == str(source_dir) and a["budget"]["encoder_from"] is None
    assert b["budget"]["train_steps"] == E + P

    # interrupted in its predictor phase (its checkpoint of step 6): resumes from it, not the source
    resumed = root / "B-resumed"
    shutil.copytree(root / "B", resumed)
    (resumed / "metrics.json").unlink()
    shutil.copy(resumed / "checkpoints" / "prev.pt", resumed / "checkpoints" / "last.pt")
    again = _run(resumed, root / "data", f"train.encoder_from={source_dir}")
    out = capfd.readouterr().out
    assert f"resuming from {resumed / 'checkpoints' / 'last.pt'} at step 6/8" in out
    assert "starting at step" not in out and "drew the" not in out
    assert again["final_train"] == b["final_train"]
    assert _equal(_trainer_state(resumed)["predictor"], sb["predictor"])

    # once checkpointed, the run needs no source: with it moved away, an interrupted run resumes,
    # a finished one is reported and re-evaluated; a fresh start without it is refused
    moved = root / "A-moved"
    source_dir.rename(moved)
    try:
        (resumed / "metrics.json").unlink()
        shutil.copy(resumed / "checkpoints" / "prev.pt", resumed / "checkpoints" / "last.pt")
        alone = _run(resumed, root / "data", f"train.encoder_from={source_dir}")
        assert alone["final_train"] == b["final_train"]
        reported = _run(resumed, root / "data", f"train.encoder_from={source_dir}")
        assert "finished run found" in capfd.readouterr().out and reported["mpc"] == alone["mpc"]
        wider = _run(resumed, root / "data", f"train.encoder_from={source_dir}",
                     "planner.num_samples=32")  # fmt: skip
        assert "re-evaluating" in capfd.readouterr().out
        assert wider["budget"]["planner"].startswith("K=32")
        with pytest.raises(ConfigError, match="train.encoder_from"):
            _run(root / "C", root / "data", f"train.encoder_from={source_dir}")
        assert not (root / "C").exists(), "refused before the run directory is claimed"
    finally:
        moved.rename(source_dir)


def test_a_streamed_run_starts_from_a_streamed_source(root):
    a = _run(root / "A-stream", root / "data", *STREAM)
    b = _run(root / "B-stream", root / "data", *STREAM, f"train.encoder_from={root / 'A-stream'}")
    sa, sb = _trainer_state(root / "A-stream"), _trainer_state(root / "B-stream")
    assert _equal(sa["predictor"], sb["predictor"]), "the stream at steps E.. is the source's"
    assert b["budget"]["data_source"] == "stream" and b["final_train"] == a["final_train"]


def test_the_trainer_refuses_a_joint_approach_or_a_trained_trainer(source):
    state = _trainer_state(source[0])
    joint_run = load_config(_compose("approach=VF_pred"))
    joint = make_trainer(joint_run, make_models(joint_run))
    with pytest.raises(ValueError, match="approach VF_pred is not Sep"):
        joint.start_after_encoder_phase(state)
    run = load_config(_compose())
    trainer = make_trainer(run, make_models(run))
    other = {**state, "phase_steps": [6, 4]}
    with pytest.raises(ValueError, match="encoder phase has 6 steps, this run's train.steps 4"):
        trainer.start_after_encoder_phase(other)
    with pytest.raises(ValueError, match="stops in its encoder phase"):
        trainer.start_after_encoder_phase({**state, "phase_index": 0, "step_in_phase": 2})
    trainer.start_after_encoder_phase(state)
    assert (trainer.global_step, trainer.phase.name) == (E, "predictor")
    with pytest.raises(ValueError, match="only a fresh one"):
        trainer.start_after_encoder_phase(state)
