"""The spatial world model (``model.kind=spatial``): shapes and errors, the conv predictor learns
the Wall step, and the recipe's builders, trainer, LatentGoalEnv and MPPI run on it."""

from pathlib import Path

import pytest
import torch
import torch.nn.functional as F
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import ModelConfig, load_config, make_models, make_planner
from torchrl_jepa.experiment.identity import differing_keys, result_config
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.models import MappedDistance
from torchrl_jepa.models.spatial import SpatialEncoder, SpatialHead, SpatialPredictor
from torchrl_jepa.tasks.wall import sim as wall

CONFIG_DIR = Path(__file__).resolve().parents[2] / "recipes" / "config"


def _run(*overrides):
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(config_name="offline_vf_jepa", overrides=["scale=smoke", *overrides])
    return load_config(cfg)


@pytest.mark.parametrize("map_size", [16, 8])
def test_encoder_predictor_head_shapes(map_size, one_thread):
    enc = SpatialEncoder(in_channels=2, map_size=map_size)
    assert enc.latent_shape == (16, map_size, map_size)
    assert enc.latent_dim == enc.out_dim == 16 * map_size**2
    pixels = torch.randint(0, 256, (2, 3, 2, 64, 64), dtype=torch.uint8)
    z = enc(pixels)
    assert z.shape == (2, 3, enc.latent_dim) and z.dtype == torch.float32
    pred = SpatialPredictor(enc.latent_shape, action_dim=2, hidden_channels=8)
    assert pred.latent_dim == enc.latent_dim and pred.action_dim == 2 and pred.residual
    assert pred(z, torch.zeros(2, 3, 2)).shape == z.shape
    assert pred.rollout(z[:, 0], torch.zeros(2, 5, 2)).shape == (2, 5, enc.latent_dim)
    assert pred.rollout(z[:, 0], torch.zeros(2, 0, 2)).shape == (2, 0, enc.latent_dim)
    bf16 = pred.to(torch.bfloat16)  # the planner's low-precision copy: float32 out
    assert bf16(z[:, 0].bfloat16(), torch.zeros(2, 2, dtype=torch.bfloat16)).dtype == torch.float32
    head = SpatialHead(enc.latent_shape, out_dim=32)
    assert head(z).shape == (2, 3, 32)
    assert head(z[:, :, None]).shape == (2, 3, 1, 32)  # any leading dims (random-goal pairs)


def test_encoder_takes_proprio_as_map_channels(one_thread):
    """The Maze encoder gets the velocity: tiled over the map, it changes every cell."""
    enc = SpatialEncoder(in_channels=3, proprio_dim=2, map_size=8, widths=(8, 8, 8)).eval()
    pixels = torch.randint(0, 256, (4, 3, 64, 64), dtype=torch.uint8)
    z0, z1 = enc(pixels, torch.zeros(4, 2)), enc(pixels, torch.ones(4, 2))
    assert z0.shape == (4, 8 * 8 * 16)
    assert (z0 - z1).reshape(4, 16, 8, 8).abs().amax(dim=(0, 1)).min() > 0
    with pytest.raises(ValueError, match=r"proprio is missing.*\[\.\.\., 2\]"):
        enc(pixels)


def test_clear_errors(one_thread):
    enc = SpatialEncoder(in_channels=2, map_size=8, widths=(8, 8, 8))
    with pytest.raises(ValueError, match=r"pixels must have shape \[\.\.\., 2, 64, 64\]"):
        enc(torch.zeros(2, 3, 64, 64, dtype=torch.uint8))
    with pytest.raises(ValueError, match="look like"):  # the pixel contract of StateEncoder
        enc(torch.rand(2, 2, 64, 64))
    with pytest.raises(ValueError, match=r"map_size must be image_size \(64\) / 2\*\*k"):
        SpatialEncoder(map_size=12)
    pred = SpatialPredictor((4, 8, 8), action_dim=2, hidden_channels=4)
    with pytest.raises(ValueError, match=r"z must have shape \[\.\.\., 256\] \(a flattened 4x8x8"):
        pred(torch.zeros(3, 255), torch.zeros(3, 2))
    with pytest.raises(ValueError, match=r"action must have shape \[\.\.\., 2\]"):
        pred(torch.zeros(3, 256), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="share leading dims"):
        pred(torch.zeros(3, 256), torch.zeros(4, 2))
    with pytest.raises(ValueError, match=r"actions must have shape \[\.\.\., T, 2\]"):
        pred.rollout(torch.zeros(256), torch.zeros(2))
    with pytest.raises(ValueError, match="latent_shape must be 3 positive ints"):
        SpatialPredictor((4, 8))
    with pytest.raises(ValueError, match=r"z must have shape \[\.\.\., 256\]"):
        SpatialHead((4, 8, 8), 16)(torch.zeros(2, 64))


def _wall_pairs(n: int, generator: torch.Generator):
    """``(z_t, a_t, z_{t+1})`` of the WB dynamics (fixed layout) through a fixed encoder: both
    channels of the true frame average-pooled 4x4 to a 2 x 16 x 16 map (x4 to unit scale)."""
    layouts = torch.tensor(wall.PLDM_LAYOUT).expand(n, 2).clone()
    start = wall.sample_free_positions(layouts, generator, margin=1.0)
    angle = torch.rand(n, generator=generator) * 2 * torch.pi
    norm = (2.0 + 0.8 * torch.randn(n, generator=generator)).clamp(0.4, 3.6)
    action = torch.stack([angle.cos(), angle.sin()], -1) * norm[:, None]
    end = wall.step_positions(start, action, layouts, 3.6)

    def encode(p):
        return 4 * F.avg_pool2d(wall.render(p, layouts).float() / 255, 4).flatten(1)

    return encode(start), action / 3.6, encode(end)


def test_spatial_predictor_learns_the_wall_step(one_thread):
    """Trained alone (300 Adam steps of 32 pairs, ~5 s), the conv predictor's one-step error on
    held-out pairs falls to a small fraction of the copy-the-input baseline (measured at
    torch.manual_seed(0): 0.063 of it; 0.063-0.17 over seeds 0-2)."""
    g = torch.Generator().manual_seed(0)
    z, a, z_next = _wall_pairs(4096, g)
    zt, at, zt_next = _wall_pairs(1024, g)
    torch.manual_seed(0)
    pred = SpatialPredictor((2, 16, 16), action_dim=2, hidden_channels=16)
    optim = torch.optim.Adam(pred.parameters(), lr=2e-3)
    for _ in range(300):
        i = torch.randint(len(z), (32,), generator=g)
        loss = F.mse_loss(pred(z[i], a[i]), z_next[i])
        optim.zero_grad()
        loss.backward()
        optim.step()
    with torch.no_grad():
        error = F.mse_loss(pred(zt, at), zt_next).item()
    copy = F.mse_loss(zt, zt_next).item()
    assert copy > 2e-3  # the agent moves: copying the input is a real baseline
    assert error < 0.25 * copy and error < 6e-4, (error, copy)


def test_layout_channels_are_the_pooled_walls_and_the_predictor_passes_them_on(one_thread):
    """``layout_grid=g``: the map's last ``g * g`` channels are the wall channel's fractions over
    each cell's ``g x g`` squares (not learned, blind to the agent), and a predictor step copies
    them bit for bit while it changes the learned ones."""
    layouts = torch.tensor([[24, 20], [40, 44]])
    positions = torch.tensor([[10.0, 30.0], [50.0, 12.0]])
    pixels = wall.render(positions, layouts)
    enc = SpatialEncoder(
        in_channels=2, widths=(8, 8, 8), map_channels=4, map_size=8, layout_channel=1, layout_grid=4
    )
    assert enc.latent_shape == (20, 8, 8) and enc.layout_channels == 16
    z = enc.eval()(pixels).reshape(2, 20, 8, 8)
    fractions = F.avg_pool2d(pixels[:, 1:].float() / 255, 2)  # 32x32: a 4x4 grid per 8x8 cell
    torch.testing.assert_close(z[:, 4:], F.pixel_unshuffle(fractions, 4), rtol=0, atol=0)
    assert z[0, 4:, 0, 3].sum() > 0 and z[0, 4:, 3, 5].sum() == 0  # layout 0's wall, free cell
    moved = enc(wall.render(positions.flip(0), layouts)).reshape(2, 20, 8, 8)
    assert torch.equal(moved[:, 4:], z[:, 4:]) and not torch.equal(moved[:, :4], z[:, :4])
    for residual in (True, False):
        pred = SpatialPredictor(enc.latent_shape, 2, 8, residual=residual, static_channels=16)
        assert pred.net[-1].out_channels == 4  # only the learned channels are predicted
        step = pred(z.flatten(1), torch.ones(2, 2)).reshape(2, 20, 8, 8)
        assert torch.equal(step[:, 4:], z[:, 4:]) and not torch.equal(step[:, :4], z[:, :4])
    with pytest.raises(ValueError, match=r"layout_grid must be 0 or a power of 2 up to .* \(8\)"):
        SpatialEncoder(map_size=8, layout_channel=1, layout_grid=3)
    with pytest.raises(ValueError, match="layout_grid=2 needs layout_channel"):
        SpatialEncoder(map_size=8, layout_grid=2)
    with pytest.raises(ValueError, match=r"static_channels must lie in \[0, 4\)"):
        SpatialPredictor((4, 8, 8), static_channels=4)


def _near_wall_steps(n: int, generator: torch.Generator, split: str):
    """Steps of the Wall dynamics on random layouts of ``split`` (``train`` or the held-out
    ``eval`` pool) that start 2-4 px from the middle wall and head at it: most are stopped
    there or pass the door, so where the agent ends depends on the layout."""
    layouts = wall.sample_layouts(n, generator, wall.layout_pool("random", split))
    side = torch.where(torch.rand(n, generator=generator) < 0.5, -1.0, 1.0)
    x = layouts[:, 0] + side * (2 + 2 * torch.rand(n, generator=generator))
    start = torch.stack([x, 4 + 56 * torch.rand(n, generator=generator)], -1)
    free = wall.is_free(start, layouts)
    start, layouts, side = start[free], layouts[free], side[free]
    angle = 0.4 * torch.randn(len(start), generator=generator) + torch.pi * (side > 0)
    norm = 2.5 + 1.1 * torch.rand(len(start), generator=generator)
    action = torch.stack([angle.cos(), angle.sin()], -1) * norm[:, None]
    end = wall.step_positions(start, action, layouts, 3.6)
    return start, end, action, layouts, wall.step_kinds(start, end, action, layouts)


def test_layout_channels_let_the_predictor_stop_the_agent_at_unseen_walls(one_thread):
    """The agent alone on the map (its channel pooled 4x4), the walls of random layouts decide
    the step: without the layout the predictor cannot know where the agent stops, with the
    layout channels (``layout_grid=2``) it learns it, and on *held-out* layouts its error on
    the wall's steps is a fraction of the blind one's (measured: 0.28-0.35 over seeds 0-2, 600
    Adam steps each, ~3 s)."""
    layout_map = SpatialEncoder(map_size=16, layout_channel=1, layout_grid=2).layout_map
    g = torch.Generator().manual_seed(0)
    train, held_out = _near_wall_steps(4096, g, "train"), _near_wall_steps(2048, g, "eval")
    assert (held_out[4] == 2).float().mean() > 0.5  # most steps are stopped by the wall

    def encode(positions, layouts, with_layout):
        pixels = wall.render(positions, layouts)
        z = 4 * F.avg_pool2d(pixels[:, :1].float() / 255, 4)
        return torch.cat([z, layout_map(pixels)] if with_layout else [z], 1).flatten(1)

    wall_error = {}
    for with_layout in (False, True):
        z, z_next = (encode(p, train[3], with_layout) for p in train[:2])
        torch.manual_seed(0)
        k = 4 if with_layout else 0
        pred = SpatialPredictor((1 + k, 16, 16), 2, hidden_channels=16, static_channels=k)
        optim = torch.optim.Adam(pred.parameters(), lr=2e-3)
        for _ in range(600):
            i = torch.randint(len(z), (32,), generator=g)
            loss = F.mse_loss(pred(z[i], train[2][i] / 3.6), z_next[i])
            optim.zero_grad()
            loss.backward()
            optim.step()
        zt, zt_next = (encode(p, held_out[3], with_layout) for p in held_out[:2])
        with torch.no_grad():
            error = (pred(zt, held_out[2] / 3.6) - zt_next)[:, :256].square().mean(1)
        wall_error[with_layout] = error[held_out[4] == 2].mean().item()
    assert wall_error[True] < 0.5 * wall_error[False], wall_error


def test_config_kind_and_spatial_fields_are_validated():
    assert ModelConfig().kind == "flat" and ModelConfig().latent_size == 512
    assert ModelConfig(kind="spatial", map_size=8).latent_size == 16 * 8 * 8
    with pytest.raises(ValueError, match=r"kind must be one of \['flat', 'spatial'\], got 'grid'"):
        ModelConfig(kind="grid")
    with pytest.raises(ValueError, match=r"map_size must be one of \[8, 16\]"):
        ModelConfig(map_size=4)
    with pytest.raises(ValueError, match="spatial_head_dim must be >= 1"):
        ModelConfig(spatial_head_dim=0)
    assert ModelConfig(kind="spatial", map_size=8, spatial_layout_grid=4).latent_size == 32 * 64
    with pytest.raises(
        ValueError, match=r"spatial_layout_grid must be 0 \(off\) or one of \[1, 2, 4\]"
    ):
        ModelConfig(map_size=16, spatial_layout_grid=8)


def test_predictor_depth_is_an_option_that_keeps_the_three_layer_checkpoints():
    three = SpatialPredictor((4, 8, 8), action_dim=2, hidden_channels=6)
    assert [k for k in three.state_dict() if k.endswith("weight")] == [
        "net.0.weight",
        "net.2.weight",
        "net.4.weight",
    ]  # the layout of the checkpoints stored before the option: they load unchanged
    five = SpatialPredictor((4, 8, 8), action_dim=2, hidden_channels=6, layers=5)
    convs = [m for m in five.net if isinstance(m, torch.nn.Conv2d)]
    assert [(c.in_channels, c.out_channels) for c in convs] == [
        (6, 6),
        (6, 6),
        (6, 6),
        (6, 6),
        (6, 4),
    ]
    assert sum(isinstance(m, torch.nn.ReLU) for m in five.net) == 4
    assert five(torch.zeros(3, 256), torch.zeros(3, 2)).shape == (3, 256)
    with pytest.raises(ValueError, match="layers must be >= 2, got 1"):
        SpatialPredictor((4, 8, 8), layers=1)
    with pytest.raises(ValueError, match="spatial_predictor_layers must be >= 2"):
        ModelConfig(spatial_predictor_layers=1)
    stored = result_config(
        {"approach": {"name": "VF"}, "model": ModelConfig(kind="spatial").__dict__}
    )
    stored.pop("model.spatial_predictor_layers")  # a run stored before the option
    now = {"approach": {"name": "VF"}, "model": ModelConfig(kind="spatial").__dict__}
    assert differing_keys(stored, result_config(now)) == []
    deeper = {**now, "model": ModelConfig(kind="spatial", spatial_predictor_layers=5).__dict__}
    assert differing_keys(stored, result_config(deeper)) == ["model.spatial_predictor_layers"]


def test_channels_last_predictor_computes_the_nchw_step_and_gradients(one_thread):
    """The channels-last layout is a speed choice only: the same step, rollout and gradients as
    NCHW maps, from the same state dict (checkpoints do not depend on it)."""
    torch.manual_seed(0)
    fast = SpatialPredictor((4, 8, 8), action_dim=2, hidden_channels=8, layers=4)
    slow = SpatialPredictor(
        (4, 8, 8), action_dim=2, hidden_channels=8, layers=4, channels_last=False
    )
    slow.load_state_dict(fast.state_dict())
    assert fast.channels_last and not slow.channels_last
    z, actions = torch.randn(3, 5, 256), torch.randn(3, 5, 6, 2)
    out_fast, out_slow = fast.rollout(z, actions), slow.rollout(z, actions)
    assert out_fast.shape == (3, 5, 6, 256) and out_fast.is_contiguous()
    torch.testing.assert_close(out_fast, out_slow)
    out_fast.square().mean().backward()
    out_slow.square().mean().backward()
    for (name, p_fast), p_slow in zip(fast.named_parameters(), slow.parameters(), strict=True):
        assert p_fast.is_contiguous(), name  # the stored weights keep their layout
        torch.testing.assert_close(p_fast.grad, p_slow.grad, msg=name)


def test_identity_of_runs_stored_before_model_kind():
    """A stored config without ``model.kind`` is the flat model's: it matches a flat run (whose
    identity drops the unused spatial keys) and is refused for a spatial one."""
    old = {"approach.name": "VF", "model.latent_dim": 512}
    flat = result_config({"approach": {"name": "VF"}, "model": ModelConfig().__dict__})
    assert "model.kind" in flat and "model.map_size" not in flat
    assert differing_keys(old, flat) == []
    spatial = result_config(
        {"approach": {"name": "VF"}, "model": ModelConfig(kind="spatial").__dict__}
    )
    assert differing_keys(old, spatial) == ["model.kind"]
    assert differing_keys(spatial, old) == ["model.kind"]


@pytest.mark.parametrize("approach", ["VF_quasi", "pred_VCReg"])
def test_make_models_trainer_and_planner_on_the_spatial_model(approach, window, one_thread):
    """Built by the recipe's builders: a VF approach's value (and planning) distance is measured
    on the head over the map, whose parameters the trainer updates; MPPI plans on the flat view."""
    from torchrl_jepa.experiment import make_trainer

    run = _run(
        "task=ws", f"approach={approach}", "model.kind=spatial", "model.map_size=8", "device=cpu"
    )
    models = make_models(run)
    d = run.model.latent_size
    assert models.encoder.latent_dim == models.predictor.latent_dim == d == 1024
    if approach == "VF_quasi":
        assert isinstance(models.value_distance, MappedDistance)
        assert isinstance(models.value_distance.latent_map, SpatialHead)
        assert models.planning_distance is models.value_distance
        head = models.value_distance.latent_map
        before = [p.detach().clone() for p in head.parameters()]
        make_trainer(run, models).train_step(window)  # the encoder phase: L_VF through the head
        assert all((p != b).any() for p, b in zip(head.parameters(), before, strict=True))
    else:
        assert models.value_distance is None
    planner = make_planner(run, models.predictor, models.planning_distance, seed=0)
    assert planner.env.latent_dim == d
    z = models.encoder.eval()(window["pixels"][:3, 0])
    plan = planner.plan(z, z.flip(0))
    assert plan.shape == (3, planner.config.horizon, 2) and torch.isfinite(plan).all()


def test_maze_spatial_encoder_gets_the_velocity(one_thread):
    run = _run("task=maze", "approach=VF", "model.kind=spatial", "model.map_size=8", "device=cpu")
    encoder = make_models(run).encoder.eval()
    assert (encoder.in_channels, encoder.proprio_dim) == (3, 2)
    pixels = torch.randint(0, 256, (2, 3, 64, 64), dtype=torch.uint8)
    assert encoder(pixels, torch.zeros(2, 2)).shape == (2, run.model.latent_size)


def test_spatial_refuses_what_it_cannot_build_before_any_work():
    from torchrl_jepa.experiment.config import ConfigError

    with pytest.raises(ConfigError, match="model.kind=spatial does not support the two-level"):
        _run("approach=two_level", "model.kind=spatial", "device=cpu")
    with pytest.raises(ConfigError, match=r"model.spatial_head_dim \(100\) must be a multiple"):
        _run("approach=VF_quasi", "model.kind=spatial", "model.spatial_head_dim=100")
    with pytest.raises(ConfigError, match="spatial_layout_grid=2 .* needs model.kind=spatial"):
        _run("model.spatial_layout_grid=2")
    with pytest.raises(ConfigError, match="task 'maze' has none"):
        _run("task=maze", "model.kind=spatial", "model.map_size=8", "model.spatial_layout_grid=2")


def test_layout_grid_builds_and_keeps_the_identity_of_runs_before_it(one_thread):
    run = _run("task=wb", "+experiment=generalize", "model.spatial_layout_grid=4", "device=cpu")
    models = make_models(run)
    assert models.encoder.latent_shape == (32, 8, 8) and models.predictor.static_channels == 16
    assert models.encoder.layout_channel == 1 and run.model.latent_size == 2048
    now = {"approach": {"name": "VF"}, "model": ModelConfig(kind="spatial").__dict__}
    stored = result_config(now)
    stored.pop("model.spatial_layout_grid")  # a run stored before the option
    assert differing_keys(stored, result_config(now)) == []
    grid = {**now, "model": ModelConfig(kind="spatial", spatial_layout_grid=2).__dict__}
    assert differing_keys(stored, result_config(grid)) == ["model.spatial_layout_grid"]


@pytest.mark.parametrize("layout_grid", [0, 4])
def test_smoke_recipe_runs_with_the_spatial_model(tmp_path, layout_grid):
    """``model.kind=spatial`` (and its layout channels) through the main recipe at smoke scale
    (~5 s each, no plots)."""
    import json
    import sys

    sys.path.insert(0, str(CONFIG_DIR.parent))
    import offline_vf_jepa

    register_config_resolvers()
    run_dir = tmp_path / "run"
    with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
        cfg = compose(
            config_name="offline_vf_jepa",
            overrides=[
                "task=wb",
                "approach=VF",
                "scale=smoke",
                "logger=none",
                "model.kind=spatial",
                "model.map_size=8",
                f"model.spatial_layout_grid={layout_grid}",
                "eval.plots=false",
                f"run_dir={run_dir}",
                f"data.root={tmp_path / 'data'}",
            ],
        )
    metrics = offline_vf_jepa.train_and_evaluate(cfg)
    assert 0.0 <= metrics["mpc"]["success_rate"] <= 1.0
    stored = json.loads((run_dir / "config.json").read_text())
    assert stored["model.kind"] == "spatial" and stored["model.map_size"] == 8
    assert stored["model.spatial_layout_grid"] == layout_grid
