"""Each yaml group of the recipe maps 1:1 onto its dataclass, every default is written once, and
every scale composes into a valid run config."""

import dataclasses
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_jepa.experiment import DataConfig, EvalConfig, ModelConfig, PlannerConfig, load_config
from torchrl_jepa.tasks import TASKS, register_config_resolvers
from torchrl_jepa.training import TrainConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"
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


@pytest.mark.parametrize("group", sorted(GROUPS))
def test_yaml_group_maps_one_to_one_onto_its_dataclass(group):
    yaml_keys = set(OmegaConf.load(CONFIG_DIR / "offline_vf_jepa.yaml")[group])
    fields = {f.name for f in dataclasses.fields(GROUPS[group])}
    assert yaml_keys == fields, (
        f"{group}: yaml only {yaml_keys - fields}, dataclass only {fields - yaml_keys}"
    )


@pytest.mark.parametrize("task", sorted(TASKS))
def test_task_yaml_holds_only_options_of_the_task(task):
    options = set(OmegaConf.load(CONFIG_DIR / "task" / f"{task}.yaml")) - {"name"}
    fields = {f.name for f in dataclasses.fields(TASKS[task]())}
    assert options <= fields and options <= {"layout", "episode_length"}


@pytest.mark.parametrize("scale", ["smoke", "default", "cpu", "paper"])
@pytest.mark.parametrize("task", sorted(TASKS))
def test_every_scale_and_task_composes_into_a_valid_run(scale, task):
    run = load_config(_compose(f"scale={scale}", f"task={task}"))
    assert run.task.name == task and run.planner.preset == run.task.planner_preset
    assert run.data.length == run.task.data_length and run.train.vcreg_over == run.task.vcreg_over
    if scale in ("cpu", "paper"):
        assert run.eval.episodes == run.task.paper_eval_episodes
    if scale == "paper":
        assert run.eval.replan_every == run.task.paper_replan_every
