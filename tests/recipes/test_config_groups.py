"""Each config group of the recipe maps 1:1 onto its dataclass, every default is written once (in
the dataclass; the yaml makes choices only), and every scale composes into a valid run config."""

import dataclasses
import re
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_jepa.experiment import DataConfig, EvalConfig, ModelConfig, PlannerConfig, load_config
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.tasks import TASKS
from torchrl_jepa.training import TrainConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"
PLANNERS_BLOCKS = ("mppi", "cem")  # planner.<name>: each registered planner's settings
GROUPS = {
    "data": DataConfig,
    "model": ModelConfig,
    "train": TrainConfig,
    "planner": PlannerConfig,
    "eval": EvalConfig,
}


def _compose(*overrides):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return compose(config_name="offline_vf_jepa", overrides=list(overrides))


# the yaml's choices over the dataclass defaults (the task's values, bf16: auto); nothing else
CHOICES = {
    "data": {"length"},
    "train": {"loss.vcreg.over", "loss.idm.action_scale", "bf16"},
    "planner": {"bf16"},
}


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_the_composed_group_holds_its_dataclass_defaults(group):
    """Keys and values: the bare composed config equals the dataclass's defaults (nested blocks:
    train.optim, train.loss.<loss>, planner.<name>) except where the yaml makes a choice (and
    the smoke scale sets its budget)."""
    from torchrl_jepa.experiment.identity import flatten
    from torchrl_jepa.experiment.schema import recipe_defaults

    cfg = flatten(OmegaConf.to_container(_compose("scale=smoke")[group], resolve=True))
    bare = flatten(OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "offline_vf_jepa.yaml")))
    smoke = flatten(OmegaConf.to_container(OmegaConf.load(CONFIG_DIR / "scale" / "smoke.yaml")))
    defaults = flatten(recipe_defaults()[group])
    fields = {f.name for f in dataclasses.fields(GROUPS[group])} - {"options"}
    assert {k.split(".")[0] for k in defaults} <= fields | set(PLANNERS_BLOCKS)
    assert set(cfg) == set(defaults), f"{group}: config only {set(cfg) - set(defaults)}"
    chosen = {k.split(".", 1)[1] for k in bare if k.startswith(f"{group}.")}
    assert chosen == CHOICES.get(group, set()), "the yaml only makes choices"
    for name, default in defaults.items():
        if name in CHOICES.get(group, ()) or f"{group}.{name}" in smoke:
            continue
        assert cfg[name] == default, (
            f"{group}.{name}: composed {cfg[name]!r}, dataclass {default!r}"
        )


def test_the_yaml_s_choices_are_the_task_s_values():
    run = load_config(_compose("task=maze"))
    assert run.data.length == run.task.data_length == 100
    assert (
        run.train.loss.vcreg.over == "batch_time"
        and run.train.loss.idm.action_scale == run.task.action_bound
    )
    assert run.planner.preset == "maze"


@pytest.mark.parametrize("task", sorted(TASKS))
def test_task_yaml_holds_only_options_of_the_task(task):
    options = set(OmegaConf.load(CONFIG_DIR / "task" / f"{task}.yaml")) - {"name"}
    fields = {f.name for f in dataclasses.fields(TASKS[task]())}
    assert options <= fields
    assert options <= {"layout", "episode_length", "noise", "door_closed", "train_layouts", "split"}


@pytest.mark.parametrize("scale", ["smoke", "default", "cpu", "paper"])
@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_scale_and_task_composes_into_a_valid_run(scale, task):
    run = load_config(_compose(f"scale={scale}", f"task={task}"))
    assert run.task.name == task and run.planner.preset == run.task.planner_preset
    assert (
        run.data.length == run.task.data_length and run.train.loss.vcreg.over == run.task.vcreg_over
    )
    paper = {"ws": (200, 1), "wb": (200, 1), "maze": (80, 4)}[task]  # the paper's protocol
    if scale in ("cpu", "paper"):
        assert run.eval.episodes == paper[0]
    if scale == "paper":
        assert run.eval.replan_every == paper[1]


def test_a_scale_budget_is_the_task_s():
    """A scale that takes its evaluation budget from the task: the task's entry for the scale,
    else its paper entry, else the default budget (a new task needs no entry anywhere)."""
    from torchrl_jepa.tasks import get_task
    from torchrl_jepa.tasks.base import DEFAULT_EVAL_BUDGET, Task

    assert get_task("wb").evaluation_budget("cpu") == {"episodes": 200, "replan_every": 2}
    assert get_task("maze").evaluation_budget("another") == {"episodes": 80, "replan_every": 4}
    bare = Task("toy", 1, 0, 1.0, 10, 10, "wall_ws", "batch")
    assert bare.evaluation_budget("paper") == DEFAULT_EVAL_BUDGET


# ---- one validation pass: every numeric key refuses a bad value, naming the key


def _numeric_keys() -> list[tuple[str, object]]:
    """``(key, hint)`` of every numeric setting of the recipe: the dataclass fields of each
    group (also those whose default is null), the task's options and the run's ``seed``."""
    import typing

    from torchrl_jepa.objectives.registry import ENCODER_LOSSES
    from torchrl_jepa.tasks import get_task
    from torchrl_jepa.training.config import OptimConfig, PredictionSettings

    blocks = {  # the train group's blocks: train.optim, train.loss.<loss>
        "train.optim": OptimConfig,
        "train.loss.prediction": PredictionSettings,
        **{f"train.loss.{n}": spec.settings for n, spec in ENCODER_LOSSES.items()},
    }
    keys = [("seed", int)]
    for group, cls in {**GROUPS, **blocks}.items():
        for name, hint in typing.get_type_hints(cls).items():
            keys.append((f"{group}.{name}", hint))
    task_hints = typing.get_type_hints(type(get_task("wb")))
    yaml_task = OmegaConf.load(CONFIG_DIR / "task" / "wb.yaml")
    keys += [(f"task.{name}", task_hints[name]) for name in yaml_task if name != "name"]

    def numeric(hint) -> bool:
        args = typing.get_args(hint) or (hint,)
        return any(a in (int, float) or numeric_list(a) for a in args)

    def numeric_list(hint) -> bool:
        return typing.get_origin(hint) is tuple and typing.get_args(hint)[0] in (int, float)

    return [(key, numeric_list(h) or any(numeric_list(a) for a in typing.get_args(h)))
            for key, h in keys if numeric(h)]  # fmt: skip


# values above a key's upper bound (the lower bound of every numeric key is 0, 1 or 2)
TOO_LARGE = {
    "train.loss.value.gamma": 1.0,
    "train.loss.value.expectile": 1.5,
    "train.loss.value.p_trajgoal": 1.5,
    "train.loss.value.p_futuregoal": 1.5,
    "train.optim.min_lr_fraction": 2.0,
    "train.loss.value.target_tau": 1.5,
    "train.loss.prediction.target_tau": 1.5,
    "task.door_closed": 1.5,
}
NUMERIC_KEYS = _numeric_keys()


def test_the_numeric_key_walk_sees_every_group():
    groups = {key.split(".")[0] for key, _ in NUMERIC_KEYS}
    assert groups == {"seed", "task", *GROUPS}
    assert len(NUMERIC_KEYS) >= 45


@pytest.mark.parametrize(("key", "is_list"), NUMERIC_KEYS, ids=[k for k, _ in NUMERIC_KEYS])
def test_every_numeric_key_refuses_a_bad_value_and_names_the_key(key, is_list):
    bad = ["-1", "abc"] + ([str(TOO_LARGE[key])] if key in TOO_LARGE else [])
    for value in bad:
        override = f"{key}=[{value}]" if is_list else f"{key}={value}"
        with pytest.raises(ValueError, match=rf"^{re.escape(key)} must"):
            load_config(_compose("scale=smoke", override))


def test_the_recipe_validates_before_touching_data(monkeypatch, tmp_path):
    """``main`` refuses a bad value before building the dataset (nothing is generated)."""
    import sys

    sys.path.insert(0, str(CONFIG_DIR.parent))
    import offline_vf_jepa

    def no_data(*args, **kwargs):
        raise AssertionError("the dataset was built before the config was validated")

    monkeypatch.setattr(offline_vf_jepa, "make_dataset", no_data)
    for override in ("planner.num_samples=0", "eval.chunk=0", "train.threads=0", "eval.seed=x"):
        cfg = _compose("scale=smoke", "logger=none", f"run_dir={tmp_path / 'run'}", override)
        with pytest.raises(ValueError, match=override.split("=")[0]):
            offline_vf_jepa.train_and_evaluate(cfg)
    assert not (tmp_path / "run").exists()


def test_planner_name_picks_mppi_or_cem():
    from torchrl_jepa.experiment import load_config, make_models, make_planner
    from torchrl_jepa.planners import CEMPlanner, MPPIPlanner

    for name, cls in (("mppi", MPPIPlanner), ("cem", CEMPlanner)):
        run = load_config(_compose("scale=smoke", f"planner.name={name}", "device=cpu"))
        models = make_models(run)
        planner = make_planner(run, models.predictor, models.planning_distance, seed=0)
        assert type(planner) is cls
    with pytest.raises(
        ValueError, match=r"planner.name must be one of \['cem', 'mppi'\], got 'ilqr'"
    ):
        load_config(_compose("planner.name=ilqr"))


def test_a_registered_planner_plugs_in_without_editing_the_builder():
    """A toy planner (random shooting: the best of K sampled plans) registered by name is
    built by the recipe's builder and plans."""
    import torch

    from torchrl_jepa.experiment import load_config, make_models, make_planner
    from torchrl_jepa.planners import PLANNERS, MPPIPlanner, register_planner

    class RandomShooting(MPPIPlanner):
        def weights(self, costs):
            return torch.nn.functional.one_hot(costs.argmin(-1), costs.shape[-1]).to(costs)

    register_planner("shooting", RandomShooting)
    try:
        run = load_config(_compose("scale=smoke", "planner.name=shooting", "device=cpu"))
        models = make_models(run)
        planner = make_planner(run, models.predictor, models.planning_distance, seed=0)
    finally:
        del PLANNERS["shooting"]
    assert type(planner) is RandomShooting
    z = torch.zeros(3, run.model.latent_dim)
    assert planner.plan(z, z).shape == (3, planner.config.horizon, 2)
    with pytest.raises(TypeError, match="MPCPlannerBase subclass"):
        register_planner("bad", object)
    with pytest.raises(ValueError, match="taken by MPPIPlanner"):
        register_planner("mppi", RandomShooting)


def test_the_table_scale_gives_every_approach_the_same_updates():
    """scale=table: E = 300 encoder updates and P = 3000 predictor updates for all ten, and
    for two_level (its prediction level: 300 joint steps, then 2700 predictor steps)."""
    from torchrl_jepa.approaches import APPROACHES
    from torchrl_jepa.experiment import load_config, make_models, make_trainer

    for approach in [*APPROACHES, "two_level"]:
        run = load_config(_compose("scale=table", f"approach={approach}", "model.encoder=tiny",
                                   "model.latent_dim=16", "device=cpu"))  # fmt: skip
        trainer = make_trainer(run, make_models(run))
        assert trainer.updates == {"encoder": 300, "predictor": 3000}, approach
        # one precision on every CPU type (bf16=auto would differ between AMX and AVX2 hosts)
        assert run.planner.bf16 is False and run.train.bf16 is False
    two_level = [(p.name, p.steps) for p in trainer.phases]
    assert two_level == [("joint", 300), ("predictor", 2700), ("planning", 300), ("map", 3000)]
    for approach in ("pred_VCReg", "two_level"):
        with pytest.raises(ValueError, match="predictor_steps must be >= train.steps"):
            load_config(_compose(f"approach={approach}", "train.predictor_steps=100"))


def test_the_run_directory_is_written_once():
    """The recipe's run_dir is the table driver's template (so the driver finds every run)."""
    from torchrl_jepa.experiment.table import hydra_run_dir

    yaml = OmegaConf.load(CONFIG_DIR / "offline_vf_jepa.yaml")
    assert OmegaConf.to_container(yaml)["run_dir"] == hydra_run_dir("outputs")


def test_the_stored_config_holds_the_value_loss_settings_a_run_uses():
    """Runs that train alike store the same config (Table 2 compares them): γ/τ from
    value_defaults or set directly read the same, and an approach without L_VF stores none."""
    from torchrl_jepa.experiment import stored_config

    defaults = "+train.loss.value.per_distance={euclidean: {gamma: 0.99, expectile: 0.8}}"
    by_default = stored_config(_compose("approach=VF", defaults))
    direct = stored_config(
        _compose("approach=VF", "train.loss.value.gamma=0.99", "train.loss.value.expectile=0.8")
    )
    assert by_default == direct
    value = direct["train"]["loss"]["value"]
    assert (value["gamma"], value["expectile"], value["per_distance"]) == (0.99, 0.8, None)
    paper = stored_config(_compose("approach=VF_quasi", defaults))  # IQE: the paper's
    value = paper["train"]["loss"]["value"]
    assert (value["gamma"], value["expectile"]) == (0.93, 0.6)
    no_value = stored_config(_compose("approach=pred_VCReg", defaults))
    assert no_value == stored_config(_compose("approach=pred_VCReg", "train.loss.value.gamma=0.5"))
    value = no_value["train"]["loss"]["value"]
    assert value["gamma"] is None and value["expectile"] is None
    assert direct["planner"]["preset"] == "wall_wb"  # resolved once, stored


def test_the_table_scale_uses_the_value_settings_the_sweep_selected():
    """scale=table's train.loss.value.per_distance are the appendix procedure's selection at that budget,
    as results/tau_gamma.md lists it (``- VF: gamma 0.99, expectile 0.8``)."""
    import re

    from torchrl_jepa.approaches import get_approach

    text = (CONFIG_DIR.parents[1] / "results" / "tau_gamma.md").read_text()
    selected = re.findall(r"^- (\w+): gamma ([\d.]+), expectile ([\d.]+)$", text, re.MULTILINE)
    assert {a for a, _, _ in selected} == {"VF", "VF_quasi"}
    defaults = OmegaConf.to_container(_compose("scale=table").train.loss.value.per_distance)
    for approach, gamma, expectile in selected:
        distance = get_approach(approach).value_distance
        assert defaults[distance] == {"gamma": float(gamma), "expectile": float(expectile)}
