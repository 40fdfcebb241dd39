"""The planner's own settings are recipe keys (``planner.<name>.*``); the planner is built from
its settings object by one builder (the recipe's and the ladder's)."""

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import ConfigError, load_config, make_models, make_planner
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.planners import CEMPlanner, MPPIPlanner, planner_defaults

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"


def _run(*overrides):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose("offline_vf_jepa", overrides=["scale=smoke", "device=cpu", *overrides])
    return load_config(cfg)


def _planner(run):
    models = make_models(run)
    return make_planner(run, models.predictor, models.planning_distance, seed=0)


def test_a_cem_setting_from_the_command_line_reaches_the_cem_planner():
    run = _run("planner.name=cem", "planner.cem.num_elites=7", "planner.cem.cost=terminal")
    planner = _planner(run)
    assert type(planner) is CEMPlanner and planner.num_elites == 7
    assert planner.config.cost == "terminal" and planner.config.num_samples == 16  # smoke's
    # the rest is the task's (WB) preset: the one source of its defaults
    preset = planner_defaults(run.task)
    assert (planner.config.temperature, planner.config.noise_sigma) == (
        preset.temperature,
        preset.noise_sigma,
    )


def test_an_mppi_setting_reaches_the_mppi_planner_and_the_budget_is_shared():
    run = _run("planner.mppi.temperature=0.02", "planner.horizon=5", "task=maze")
    planner = _planner(run)
    assert type(planner) is MPPIPlanner
    assert (planner.config.temperature, planner.config.horizon) == (0.02, 5)
    assert planner.config.action_scale == planner_defaults(run.task).action_scale  # Maze's
    noise = _planner(_run("planner.mppi.noise_std=0.5")).config  # replaces the preset's sigma
    assert (noise.noise_std, noise.noise_sigma, noise.init_std) == (0.5, None, 0.5)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("+planner.cem.num_elite=7", r"planner.cem has no key 'num_elite' \(did you mean 'num_elites'\?\)"),
        ("planner.cem.num_elites=7", r"planner.cem.num_elites is set, but the planner is 'mppi'"),
        ("planner.mppi.temperature=0", r"planner.mppi.temperature must be > 0, got 0"),
        ("planner.mppi.cost=best", r"planner.mppi.cost must be one of"),
        ("+planner.ilqr.x=1", r"planner has no key 'ilqr'"),
    ],
)  # fmt: skip
def test_a_wrong_planner_key_names_it(override, message):
    with pytest.raises(ConfigError, match=message):
        _run(override)


def test_a_wrong_cem_value_names_its_key():
    with pytest.raises(ConfigError, match=r"planner.cem.num_elites must be an int in \[1, "):
        _run("planner.name=cem", "planner.cem.num_elites=100")


def test_the_summary_names_the_planner_used():
    from torchrl_jepa.experiment.report import summary

    budget = {"num_trajectories": 1, "encoder": "tiny", "train_steps": 1, "batch_size": 1}
    mpc = {"success_rate": 0.5, "success_ci95_low": 0.1, "success_ci95_high": 0.9,
           "episodes": 2, "random_policy_success_rate": 0.0, "mean_final_distance": 1.0,
           "mean_steps_to_success": None}  # fmt: skip
    metrics = {"mpc": mpc, "task": "wb", "approach": "VF", "scale": "smoke", "seed": 0,
               "seconds": {}, "budget": {**budget, "planner": "K=16 H=8 I=1",
                                         "planner_name": "cem"}}  # fmt: skip
    assert "CEM K=16 H=8 I=1" in summary(metrics, Path("/nonexistent"))
