"""The arithmetic of the cost benchmarks (their measurements are not tested: machines differ)."""

import importlib.util
import sys
from pathlib import Path

import pytest
import torch

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _metrics(train=100.0, encode=None, steps=40, phase_steps=20, episodes=2):
    seconds = {"data": 3.0, "train": train, "eval": 50.0, "value_quality": 7.0}
    if encode is not None:
        seconds["train_encode_latents"] = encode
    return {
        "seconds": seconds,
        "budget": {"train_steps": steps},
        "config": {"train": {"steps": phase_steps}},
        "mpc": {"episodes": episodes},
    }


def test_the_paper_cost_projection_scales_steps_and_episodes_but_not_one_off_work():
    project = _load("project_paper_cost").project
    same = project(_metrics(), paper_steps=20, paper_episodes=2)  # the run itself
    assert same == pytest.approx({"train": 100.0, "eval": 50.0, "other": 10.0, "total": 160.0})
    # two phases of 20 steps -> of 7500; 2 episodes -> 200; the 30 s encoding is paid once
    full = project(_metrics(encode=30.0), paper_steps=7500, paper_episodes=200)
    assert full["train"] == pytest.approx(70.0 * 7500 / 20 + 30.0)
    assert full["eval"] == pytest.approx(50.0 * 100) and full["other"] == pytest.approx(10.0)
    one_phase = project(_metrics(steps=20), paper_steps=7500, paper_episodes=2)
    assert one_phase["train"] == pytest.approx(100.0 * 7500 / 20)


def test_the_cost_counter_counts_flops_and_launches_but_not_views():
    floor_module = _load("paper_cost_floor")
    a, b = torch.randn(8, 16), torch.randn(16, 4)
    with floor_module.Counter() as counter:
        c = a @ b  # one launch, 2 * 8 * 16 * 4 FLOPs
        c.t()[:3], c.view(-1), c.reshape(2, -1)  # views: no launch
        (c + 1).sum().item()  # two launches and one sync
    assert counter.flops == 2 * 8 * 16 * 4
    assert counter.ops == 3 and counter.syncs == 1
    assert floor_module.floor(1e15, 1e6, peak_tflops=1000.0, launch_us=5.0) == pytest.approx(5.0)
    assert floor_module.floor(1e15, 1e3, peak_tflops=1000.0, launch_us=5.0) == pytest.approx(1.0)


def test_the_layout_comparison_copies_only_spatial_predictors_and_divides_the_pair(capsys):
    from types import SimpleNamespace

    from torchrl_jepa.models import Predictor
    from torchrl_jepa.models.spatial import SpatialPredictor

    bench = _load("bench_spatial_planning")
    spatial = SimpleNamespace(predictor=SpatialPredictor((4, 8, 8), hidden_channels=4))
    flat = SimpleNamespace(predictor=Predictor(latent_dim=8, action_dim=2, hidden_dims=(4,)))
    built = bench.with_nchw_copies({"s": ("run", spatial), "f": ("run", flat)})
    assert list(built) == ["s", "s/nchw", "f"]
    assert spatial.predictor.channels_last and not built["s/nchw"][1].predictor.channels_last
    bench.print_layout_ratios({"s": 2.0, "s/nchw": 3.0, "f": 1.0})
    assert "s 1.50x" in capsys.readouterr().out
