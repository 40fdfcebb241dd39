"""``train.loss.prediction.wall_weight``: L_pred's weight of the steps the layout decides (the
Wall's steps stopped by the middle wall or through its door), validated where it cannot act,
labelled from the data and carried by every training window."""

import pytest
import torch
from tensordict import TensorDict
from test_prediction_distance import _run

from torchrl_jepa import get_task
from torchrl_jepa.experiment import make_models
from torchrl_jepa.experiment.build import make_sampler, make_trainer
from torchrl_jepa.experiment.identity import ADDED_KEY_DEFAULTS
from torchrl_jepa.generate import generate_dataset
from torchrl_jepa.tasks.wall import sim as wall


@pytest.mark.parametrize(
    "overrides, match",
    [
        (["train.loss.prediction.wall_weight=-1"], "train.loss.prediction.wall_weight"),
        (["task=maze"], "the maze task does not label them"),
        (["task.noise=0.5"], "needs noise-free steps"),
    ],
)
def test_refused_where_it_cannot_act(overrides, match):
    with pytest.raises(ValueError, match=match):
        _run("train.loss.prediction.wall_weight=4.0", *overrides)


def test_the_wall_weighs_the_steps_its_wall_and_door_decide():
    task = get_task("wb", layout="random")
    # one trajectory on the layout (wall x = 30, door y in [27.5, 36.5]): right into the wall's
    # face, down along it to the door, through it, then on
    actions = torch.tensor([[2.0, 1.0], [3.5, 0.0], [3.5, 0.0], [0.0, 3.5], [0.0, 3.5],
                            [0.0, 3.5], [3.5, 0.0], [3.5, 0.0], [3.5, 0.0], [0.0, 0.0]])  # fmt: skip
    layouts = torch.tensor([30, 32]).expand(len(actions), 2)
    positions = [torch.tensor([[22.0, 20.0]])]
    for a in actions[:-1]:
        positions.append(wall.step_positions(positions[-1], a[None], layouts[:1], 3.6))
    window = TensorDict(
        position=torch.cat(positions)[None], action=actions[None], layout=layouts[None],
        batch_size=[1, len(actions)],
    )  # fmt: skip
    p = window["position"][0]
    kinds = wall.step_kinds(p[:-1], p[1:], actions[:-1], layouts[:-1]).tolist()
    assert {0, 2, 3} <= set(kinds), kinds  # walked, met the wall, crossed
    w = task.wall_step_weights(window, 5.0)[0]
    assert w.shape == (len(actions),) and w[-1] == 1.0  # the last frame's action is outside
    assert w[:-1].tolist() == [5.0 if k in (2, 3) else 1.0 for k in kinds]
    noisy = get_task("wb", layout="random", noise=0.5)
    with pytest.raises(ValueError, match="noise-free steps"):
        noisy.wall_step_weights(window, 5.0)
    with pytest.raises(NotImplementedError, match="maze task does not say"):
        get_task("maze").wall_step_weights(window, 5.0)


def test_every_training_window_carries_the_weights(tmp_path):
    run = _run("device=cpu", "task=wb", "train.loss.prediction.wall_weight=4.0", "approach=VF")
    data = generate_dataset("wb", tmp_path / "wb", num_trajectories=16, seed=1, progress=False)
    trainer = make_trainer(run, make_models(run))
    assert all(p.losses["pred"].weighted for p in trainer.phases if "pred" in p.losses)
    sampler = make_sampler(run, trainer, data, torch.Generator().manual_seed(0))
    window = sampler()
    weights = window["step_weight"]
    assert weights.shape == window.shape
    assert set(weights.unique().tolist()) <= {1.0, 4.0} and (weights[:, -1] == 1).all()
    expected = run.task.wall_step_weights(window, 4.0)
    assert torch.equal(weights, expected)


def test_off_by_default_and_in_the_run_identity():
    run = _run("approach=VF")
    assert run.train.loss.prediction.wall_weight == 1.0
    trainer = make_trainer(run, make_models(run))
    assert not any(p.losses["pred"].weighted for p in trainer.phases if "pred" in p.losses)
    assert ADDED_KEY_DEFAULTS["train.loss.prediction.wall_weight"] == 1.0
