"""``train.loss.value.random_goals=layout``: L_VF's random trajectory goals from the state's own
layout, validated with the other keys and wired from the task's layout key to the sampler."""

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import load_config, make_models
from torchrl_jepa.experiment.build import make_dataset, make_sampler, make_trainer
from torchrl_jepa.experiment.resolvers import register_config_resolvers

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"

LAYOUT_GOALS = ("train.loss.value.goals=trajectory", "train.loss.value.p_trajgoal=0.0",
                "train.loss.value.random_goals=layout")  # fmt: skip


def _run(*overrides):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        return load_config(compose(config_name="offline_vf_jepa", overrides=list(overrides)))


def test_bad_values_name_the_key():
    with pytest.raises(
        ValueError, match=r"train.loss.value.random_goals must be one of \['dataset', 'layout'\]"
    ):
        _run("scale=smoke", "train.loss.value.random_goals=batch")
    for no_random_goals in (["train.loss.value.goals=batch"],
                            [*LAYOUT_GOALS[:2], "train.loss.value.p_futuregoal=1.0"]):  # fmt: skip
        with pytest.raises(ValueError, match="random_goals='layout' picks where the random"):
            _run("scale=smoke", *no_random_goals, "train.loss.value.random_goals=layout")


def _goals(tmp_path, *overrides):
    run = _run("scale=smoke", "approach=VF", f"data.root={tmp_path}", "device=cpu", *overrides)
    dataset = make_dataset(run, progress=False)
    trainer = make_trainer(run, make_models(run))
    batch = make_sampler(run, trainer, dataset, torch.Generator().manual_seed(0))()
    layout = dataset.data["layout"].clone()
    frames = dataset.frames_per_trajectory
    goal_index = batch["goal", "episode"] * frames + batch["goal", "step"]
    state_index = batch["episode"] * frames + batch["step"]
    return layout[goal_index], layout[state_index], batch["goal", "episode"], batch["episode"]


def test_goals_come_from_the_state_s_layout(tmp_path):
    goal_layout, state_layout, goal_episode, episode = _goals(
        tmp_path, "task=wb", "task.layout=random", *LAYOUT_GOALS
    )
    assert torch.equal(goal_layout, state_layout)
    stream = ("data.source=stream", "data.stream_capacity=16", "data.stream_refresh=8")
    goal_layout, state_layout, _, _ = _goals(
        tmp_path, "task=wb", "task.layout=random", *stream, *LAYOUT_GOALS
    )
    assert torch.equal(goal_layout, state_layout), "the stream's layouts too"
    # the fixed layout: every trajectory is of the state's layout, so other ones are drawn
    goal_layout, state_layout, goal_episode, episode = _goals(
        tmp_path, "task=wb", "task.layout=fixed", *LAYOUT_GOALS
    )
    assert torch.equal(goal_layout, state_layout)
    assert (goal_episode != episode).float().mean() > 0.5
