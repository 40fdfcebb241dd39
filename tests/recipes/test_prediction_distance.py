"""``train.loss.prediction.distance_coeff``: L_pred plus the squared planning distance between
predictions and targets, validated where it cannot act and wired, frozen, into the predictor
phase of the approaches that learn a value distance first."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import load_config, make_models
from torchrl_jepa.experiment.build import make_trainer
from torchrl_jepa.experiment.identity import ADDED_KEY_DEFAULTS
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.training.optim import trained_parameters

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"


def _run(*overrides):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="offline_vf_jepa", overrides=["scale=smoke", *overrides])
    return load_config(cfg)


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["train.loss.prediction.distance_coeff=-1"], "train.loss.prediction.distance_coeff"),
        (["approach=pred_VCReg"], "approach pred_VCReg has none"),
        (["approach=two_level"], "approach two_level has none"),
        (["approach=VF_pred"], "only with train.predictor_steps > train.steps"),
    ],
)
def test_refused_where_it_cannot_act(overrides, match):
    with pytest.raises(ValueError, match=match):
        _run("train.loss.prediction.distance_coeff=2.0", *overrides)


@pytest.mark.parametrize(
    "overrides",
    [
        ["approach=VF", "model.kind=spatial", "model.map_size=8"],
        ["approach=VF_quasi"],
        ["approach=VF_pred", "train.steps=4", "train.predictor_steps=8"],
    ],
)
def test_the_predictor_phase_weighs_the_frozen_value_distance(overrides):
    run = _run("device=cpu", "train.loss.prediction.distance_coeff=2.0", *overrides)
    models = make_models(run)
    trainer = make_trainer(run, models)
    phase = trainer.phases[-1]
    loss = phase.losses["pred"]
    assert phase.name == "predictor" and loss.distance is models.value_distance
    assert loss.distance_coeff == 2.0 and any(m is models.value_distance for m in phase.frozen)
    trained = {id(p) for p in trained_parameters(phase)}
    assert trained == {id(p) for p in models.predictor.parameters()}  # not the head
    for earlier in trainer.phases[:-1]:  # the encoder / joint phase: the paper's L_pred
        assert "pred" not in earlier.losses or earlier.losses["pred"].distance is None


def test_off_by_default_and_in_the_run_identity():
    run = _run("approach=VF")
    assert run.train.loss.prediction.distance_coeff == 0.0
    trainer = make_trainer(run, make_models(run))
    assert trainer.phases[-1].losses["pred"].distance is None
    assert ADDED_KEY_DEFAULTS["train.loss.prediction.distance_coeff"] == 0.0
