"""Tasks: the registry, the Wall layout modes (fixed: one layout everywhere; random: evaluation
layouts disjoint from the dataset's), dataset identity and the checks that refuse a cache of the
other mode."""

import pytest
import torch

from torchrl_jepa import TASKS, MazeTask, WallTask, get_task, save_dataset
from torchrl_jepa.data import load_dataset
from torchrl_jepa.tasks import task_from_config
from torchrl_jepa.tasks.wall import sim as wall


def _layout_set(layouts: torch.Tensor) -> set[tuple[int, int]]:
    return {tuple(x) for x in layouts.reshape(-1, 2).tolist()}


def test_registry_and_options():
    assert set(TASKS) == {"ws", "wb", "maze"}
    wb = get_task("wb")
    assert isinstance(wb, WallTask) and wb.layout == "fixed", "Table-2 tasks default to fixed"
    assert (wb.action_bound, wb.episode_length, wb.planner_preset) == (3.6, 64, "wall_wb")
    assert get_task("ws").episode_length == 200 and get_task("ws").action_bound == 1.8
    maze = get_task("maze")
    assert isinstance(maze, MazeTask) and maze.proprio_dim == 2 and maze.in_channels == 3
    assert get_task("wb", episode_length=24).episode_length == 24
    assert get_task("wb", layout="random").label == "wb-random" and maze.label == "maze"
    with pytest.raises(ValueError, match="unknown task 'wc'"):
        get_task("wc")
    with pytest.raises(ValueError, match=r"task 'maze' has no option\(s\) \['layout'\]"):
        get_task("maze", layout="fixed")
    with pytest.raises(ValueError, match="layout must be one of"):
        get_task("wb", layout="sometimes")
    cfg = {"name": "wb", "layout": "random", "episode_length": None}
    assert task_from_config(cfg) == get_task("wb", layout="random")


def test_layout_pools():
    fixed_train, fixed_eval = wall.layout_pool("fixed", "train"), wall.layout_pool("fixed", "eval")
    assert _layout_set(fixed_train) == _layout_set(fixed_eval) == {wall.PLDM_LAYOUT}
    train, held_out = wall.layout_pool("random", "train"), wall.layout_pool("random", "eval")
    everything = _layout_set(wall.all_layouts())
    assert len(everything) == 24 * 44
    assert not _layout_set(train) & _layout_set(held_out)
    assert _layout_set(train) | _layout_set(held_out) == everything
    assert len(held_out) == round(wall.HELDOUT_LAYOUT_FRACTION * len(everything))
    assert torch.equal(held_out, wall.layout_pool("random", "eval")), "the split is fixed"


def test_validation_split_is_carved_from_the_train_layouts_only():
    train, held_out = wall.layout_pool("random", "train"), wall.layout_pool("random", "eval")
    fit, val = wall.layout_pool("validation", "train"), wall.layout_pool("validation", "eval")
    assert not _layout_set(fit) & _layout_set(val)
    assert _layout_set(fit) | _layout_set(val) == _layout_set(train)
    assert not (_layout_set(fit) | _layout_set(val)) & _layout_set(held_out)
    assert len(val) == round(wall.VALIDATION_LAYOUT_FRACTION * len(train))
    task = get_task("wb", layout="validation")
    data, meta = task.generate(300, seed=0, progress=False)
    seen = _layout_set(data["layout"])
    assert meta["layout_mode"] == "validation" and seen <= _layout_set(fit)
    problems = _layout_set(task.evaluation_problems(200, seed=1_000_003).layouts)
    assert problems <= _layout_set(val) and not problems & seen
    assert task.label == "wb-validation"
    assert task.dataset_name(10, 64, 0) != get_task("wb", layout="random").dataset_name(10, 64, 0)


def test_train_layouts_draws_the_data_from_a_nested_subset_of_the_train_pool(tmp_path):
    """``train_layouts`` N (PLDM's "training maps" curve): the data's layouts are N fixed train
    layouts (a smaller N's among a larger one's), the evaluation layouts are unchanged, and N
    names the dataset, its meta and the run."""
    small, large = (get_task("wb", layout="validation", train_layouts=n) for n in (10, 40))
    full = get_task("wb", layout="validation")
    assert len(small.layouts("train")) == 10 and len(large.layouts("train")) == 40
    assert _layout_set(small.layouts("train")) < _layout_set(large.layouts("train"))
    assert _layout_set(large.layouts("train")) < _layout_set(full.layouts("train"))
    assert torch.equal(small.layouts("eval"), full.layouts("eval"))
    data, meta = small.generate(60, seed=0, progress=False)
    seen = _layout_set(data["layout"])
    assert seen <= _layout_set(small.layouts("train")) and len(seen) > 5  # 6 per layout
    assert (
        meta["train_layouts"] == 10
        and "train_layouts" not in full.generate(2, seed=0, length=4, progress=False)[1]
    )
    assert small.label == "wb-validation-train_layouts10" and full.label == "wb-validation"
    assert small.dataset_name(60, 64, 0) != full.dataset_name(60, 64, 0)
    path = save_dataset(data, meta, tmp_path / "d")
    with pytest.raises(ValueError, match="train_layouts 10 \\(want 40\\)"):
        large.check_meta(load_dataset(path).meta, path)
    with pytest.raises(ValueError, match="train_layouts needs layout random or validation"):
        get_task("wb", layout="fixed", train_layouts=5)
    with pytest.raises(ValueError, match="train_layouts must lie in \\[0, 718\\], got 719"):
        get_task("wb", layout="validation", train_layouts=719)


def test_fixed_mode_uses_one_layout_for_data_problems_and_value_quality():
    task = get_task("wb", layout="fixed")
    data, meta = task.generate(40, seed=3, progress=False)
    assert _layout_set(data["layout"]) == {wall.PLDM_LAYOUT}
    assert meta["layout_mode"] == "fixed" and meta["preset"] == "wb"
    problems = task.evaluation_problems(30, seed=5)
    assert _layout_set(problems.layouts) == {wall.PLDM_LAYOUT}
    # start and goal in opposite rooms of that layout
    assert (
        wall.side_of_wall(problems.start, problems.layouts)
        != wall.side_of_wall(problems.goal, problems.layouts)
    ).all()
    walls = []

    def encode(pixels):
        walls.append(pixels[:, 1].clone())
        return pixels[:, 0].flatten(1).float()

    quality = task.value_quality(encode, lambda a, b: (a - b).norm(dim=-1), num_pairs=40, seed=1)
    assert quality["num_pairs"] == 40
    expected = wall.render_walls(torch.tensor([wall.PLDM_LAYOUT]))[0]
    assert all(torch.equal(w, expected) for frames in walls for w in frames)


def test_random_mode_evaluates_on_layouts_not_in_the_dataset():
    task = get_task("wb", layout="random")
    data, meta = task.generate(200, seed=0, progress=False)
    seen = _layout_set(data["layout"])
    assert meta["layout_mode"] == "random" and len(seen) > 100, "a layout per trajectory"
    problems = task.evaluation_problems(200, seed=1_000_003)
    unseen = _layout_set(problems.layouts)
    assert len(unseen) > 50 and not seen & unseen
    assert unseen <= _layout_set(wall.layout_pool("random", "eval"))


def test_dataset_names_and_meta_checks_carry_the_mode(tmp_path):
    fixed, random = get_task("wb", layout="fixed"), get_task("wb", layout="random")
    assert fixed.dataset_name(10, 64, 0) != random.dataset_name(10, 64, 0)
    data, meta = fixed.generate(4, seed=0, length=8, progress=False)
    path = save_dataset(data, meta, tmp_path / "d")
    ds = load_dataset(path)
    fixed.check_meta(ds.meta, path)
    with pytest.raises(ValueError, match="layout mode 'fixed'.*asks for 'wb' with 'random'"):
        random.check_meta(ds.meta, path)
    with pytest.raises(ValueError, match="task 'wb'.*asks for 'ws'"):
        get_task("ws").check_meta(ds.meta, path)
    legacy = {k: v for k, v in ds.meta.items() if k != "layout_mode"}  # written before modes
    with pytest.raises(ValueError, match="layout mode None"):
        fixed.check_meta(legacy, path)


def test_random_policy_floor_and_problems_are_deterministic():
    task = get_task("wb")
    a = task.evaluation_problems(12, seed=4)
    b = task.evaluation_problems(12, seed=4)
    assert torch.equal(a.start, b.start) and torch.equal(a.goal, b.goal)
    assert not torch.equal(a.start, task.evaluation_problems(12, seed=5).start)
    assert a[2:5].start.shape == (3, 2) and len(a[2:5]) == 3
    rate = task.random_policy_success(20, seed=4)
    assert rate == task.random_policy_success(20, seed=4) and 0.0 <= rate <= 0.2


def test_a_new_task_is_one_module_and_one_registry_entry(tmp_path):
    """A toy task — a Wall variant with its own action statistics, episode length, MPPI preset
    and table label, written the way a task module is — registered with one call, runs the
    recipe end to end at smoke scale (``task.name=toy``), and nothing else was edited."""
    import json
    import sys
    from dataclasses import dataclass
    from pathlib import Path
    from typing import ClassVar

    from hydra import compose, initialize_config_dir

    from torchrl_jepa.planners.mppi import PRESETS, MPPIConfig, register_preset
    from torchrl_jepa.tasks import TASKS, WallTask, get_task, register_task
    from torchrl_jepa.tasks.wall.sim import WallPreset

    # ---- the toy task's module
    arena = WallPreset("toy", max_norm=2.7, norm_mean=1.5, norm_std=0.6, norm_min=0.3,
                       episode_length=40)  # fmt: skip
    planner = register_preset(MPPIConfig(name="toy", num_samples=64, horizon=16,
                                         temperature=0.005, noise_sigma=12.0, action_scale=1.1))  # fmt: skip

    @dataclass(frozen=True)
    class ToyTask(WallTask):
        table_label: ClassVar[str] = "Toy"

    def toy(**options) -> ToyTask:
        task = ToyTask(name="toy", in_channels=2, proprio_dim=0, action_bound=arena.max_norm,
                       episode_length=arena.episode_length, data_length=32,
                       planner_preset=planner.name, vcreg_over="batch", arena=arena)  # fmt: skip
        return task.with_options(**options)

    register_task("toy", toy)
    # ----
    root = Path(__file__).resolve().parents[1]
    sys.path.insert(0, str(root / "recipes"))
    import offline_vf_jepa

    try:
        assert (
            get_task("toy").column == "Toy"
            and get_task("toy", layout="random").label == "toy-random"
        )
        overrides = ["scale=smoke", "logger=none", "task.name=toy", "approach=VF",
                     f"data.root={tmp_path / 'data'}", f"run_dir={tmp_path / 'run'}"]  # fmt: skip
        with initialize_config_dir(config_dir=str(root / "recipes" / "config"), version_base="1.3"):
            metrics = offline_vf_jepa.train_and_evaluate(
                compose("offline_vf_jepa", overrides=overrides)
            )
    finally:
        del TASKS["toy"], PRESETS["toy"]
    assert metrics["task"] == "toy" and metrics["config"]["planner"]["preset"] == "toy"
    assert metrics["config"]["data"]["length"] == 32 and metrics["mpc"]["episodes"] == 2
    meta = json.loads(
        next((tmp_path / "data").glob("toy-fixed-n16-len32-seed0/meta.json")).read_text()
    )
    assert meta["preset"] == "toy" and meta["action_max_norm"] == 2.7
    assert 1.3 < meta["action_norm_mean"] < 1.8  # the toy's N(1.5, 0.6), not WS's 1.0 or WB's 2.0


def test_importing_the_library_loads_no_simulator_and_no_harness():
    import subprocess
    import sys

    heavy = (
        "mujoco",
        "gymnasium_robotics",
        "hydra",
        "omegaconf",
        "wandb",
        "matplotlib",
        "submitit",
    )
    # torchrl.envs itself imports mujoco when it is installed (torchrl.envs.custom.mujoco): the
    # library must add nothing to what torchrl loads
    code = (
        "import sys, torchrl.envs; before = set(sys.modules); import torchrl_jepa;"
        " from torchrl_jepa import ValueDistanceLoss, MPPIPlanner;"
        f" print([m for m in {heavy!r} if m in sys.modules and m not in before])"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
    from torchrl_jepa import MazeEnv  # on first use

    assert MazeEnv.__name__ == "MazeEnv"


def test_the_maze_validation_split_holds_out_a_training_maze_and_never_an_evaluation_one():
    from torchrl_jepa.tasks.maze import layouts as mazes

    def keys(layouts):
        return {c.tobytes() for c in layouts}

    test = get_task("maze")
    val = get_task("maze", split="validation")
    train, held_out = keys(test.layouts("train")), keys(test.layouts("eval"))
    fit, chosen = keys(val.layouts("train")), keys(val.layouts("eval"))
    assert len(train) == 5 and len(fit) == 4 and len(chosen) == 1
    assert fit | chosen == train and not fit & chosen and not (fit | chosen) & held_out
    problems = val.evaluation_problems(12, seed=3)
    assert keys(problems.layouts.numpy()) == chosen
    assert val.label == "maze-validation" and test.label == "maze"
    assert val.dataset_name(10, 100, 0) != test.dataset_name(10, 100, 0)
    with pytest.raises(ValueError, match="split must be one of"):
        get_task("maze", split="valid")
    assert keys(mazes.split_layouts("test", "eval")) == held_out
