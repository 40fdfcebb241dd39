"""The planning ladder's oracles: state read-back, true dynamics, geodesic and discounted-value
costs, the learned-distance table, and the ladder script on a smoke run."""

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from code_record import same_checkout

from torchrl_jepa import MPPIPlanner, evaluate, get_task
from torchrl_jepa.envs.latent import LatentGoalEnv
from torchrl_jepa.tasks.wall import sim as wall
from torchrl_jepa.tasks.wall.oracles import (
    STATE_DIM,
    DiscountedValueCost,
    GeodesicCost,
    LearnedDistanceTable,
    TrueWallDynamics,
    read_wall_state,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def _problems(n=30, seed=3, layout="random"):
    return get_task("wb", layout=layout).evaluation_problems(n, seed)


def test_state_read_back_and_costs():
    p = _problems()
    z = read_wall_state(wall.render(p.start, p.layouts))
    g = read_wall_state(wall.render(p.goal, p.layouts))
    assert z.shape == (30, STATE_DIM)
    assert torch.allclose(z[:, :2], p.start, atol=0.15)
    assert torch.equal(z[:, 2:4].long(), p.layouts)
    true = wall.geodesic_distance(z[:, :2], g[:, :2], p.layouts)
    assert torch.allclose(GeodesicCost()(z, g), true, atol=1e-3)
    assert torch.allclose(GeodesicCost()(g, g), torch.zeros(30), atol=1e-4)
    cost = DiscountedValueCost(0.9, 2.0)(z, g)
    assert torch.allclose(cost, (1 - 0.9 ** (true / 2.0)) / 0.1, atol=1e-3)
    assert (cost < 10).all(), "saturates below 1 / (1 - gamma)"
    with pytest.raises(ValueError, match="gamma must lie in"):
        DiscountedValueCost(1.0, 2.0)


def test_true_dynamics_is_the_simulator():
    p = _problems(8)
    z = read_wall_state(wall.render(p.start, p.layouts))
    a = torch.randn(8, 2) * 3
    nxt = TrueWallDynamics(3.6)(z, a)
    expected = wall.step_positions(z[:, :2], a, p.layouts, 3.6)
    assert torch.allclose(nxt[:, :2], expected) and torch.equal(nxt[:, 2:], z[:, 2:])


def test_distance_table_is_exact_on_the_grid_and_close_between():
    def encode(pixels):  # a smooth "learned" latent: the blob's centroid
        return read_wall_state(pixels)[:, :2]

    table = LearnedDistanceTable(encode, lambda a, b: (a - b).norm(dim=-1), grid_step=1.0)
    layout, goal = wall.PLDM_LAYOUT, torch.tensor([50.0, 40.0])
    grid = table.coords[[3, 10, 40]]
    positions = torch.stack([grid, grid.flip(0)], -1)
    exact = (
        encode(wall.render(positions, torch.tensor([layout]).expand(3, 2)))
        - encode(wall.render(goal[None], torch.tensor([layout])))
    ).norm(dim=-1)
    assert torch.allclose(table.lookup(positions, table.table(goal, layout)), exact, atol=1e-4)
    err = table.interpolation_error(goal, layout, num=200)
    assert err["mean_abs_error"] < 0.05 * err["mean_distance"]
    # through the cost interface: rows grouped by goal
    z = torch.cat([positions, torch.tensor([layout]).float().expand(3, 2), torch.zeros(3, 4)], -1)
    g = torch.cat([goal, torch.tensor(layout).float(), torch.zeros(4)])[None].expand(3, -1)
    assert torch.allclose(table(z, g), exact, atol=1e-4)


@pytest.mark.slow
def test_ladder_row_a_solves_wb_at_the_cpu_budget():
    """Row (a): the true model and cost, scale=cpu's planner (K = 500, H = 64, replan every 2)."""
    task = get_task("wb")
    env = LatentGoalEnv(
        TrueWallDynamics(task.action_bound),
        GeodesicCost(),
        latent_dim=STATE_DIM,
        action_bound=task.action_bound,
    )
    planner = MPPIPlanner(env, "wall_wb", seed=0, num_samples=500, horizon=64, iterations=1)
    result = evaluate(
        task,
        read_wall_state,
        planner,
        episodes=40,
        seed=1_000_003,
        replan_every=2,
        chunk=20,
        progress=False,
    )
    rate = result.metrics()["success_rate"]
    print(f"ladder (a), 40 WB fixed-layout problems, K=500 H=64 replan 2: {rate:.3f}")
    assert rate >= 0.9


ENV = {"MUJOCO_GL": "egl", "WANDB_MODE": "offline", "PATH": "/usr/bin:/bin"}


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    """A finished ``scale=smoke`` WS run: ``(its directory, the working directory)``."""
    tmp_path = tmp_path_factory.mktemp("smoke")
    run_dir = tmp_path / "run"
    common = [f"run_dir={run_dir}", f"data.root={tmp_path / 'data'}", "scale=smoke", "logger=none"]
    subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "offline_vf_jepa.py"), *common, "eval.plots=false"],
        check=True,
        cwd=tmp_path,
        env=ENV,
        capture_output=True,
    )
    return run_dir, tmp_path


@pytest.mark.slow
def test_ladder_script_runs_every_row_on_a_smoke_run(smoke_run):
    run_dir, tmp_path = smoke_run
    env = ENV
    ladder = [sys.executable, str(ROOT / "recipes" / "diagnose_planning.py"), str(run_dir)]
    elsewhere = tmp_path / "elsewhere"  # not the run's: refused, never generated there
    refused = subprocess.run([*ladder, "--data-root", str(elsewhere)], cwd=tmp_path, env=env,
                             capture_output=True, text=True)  # fmt: skip
    assert refused.returncode == 2 and "missing" in refused.stderr and not elsewhere.exists()
    out = subprocess.run(
        [*ladder, "--budgets", "32:4", "--grid-step", "4", "--data-root", str(tmp_path / "data")],
        check=True,
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
    )
    # the fp32 row exists where the run planned in bf16 (planner.bf16=auto: CPUs with bf16 units)
    bf16 = json.loads((run_dir / "config.json").read_text())["planner.bf16"]
    names = ["(a) true dynamics", "(b) true dynamics", "(c) true dynamics", "(d) learned", "K=32"]
    for name in names + (["fp32"] if bf16 else []):
        assert name in out.stdout
    assert ("fp32 imagined" in out.stdout) == bf16
    report = (run_dir / "diagnosis" / "ladder.md").read_text()
    assert report.count("| (") == 5 + bf16 and "|table − exact|" in report
    assert (run_dir / "diagnosis" / "ladder.png").stat().st_size > 1000
    # only the budget rows, one with its own horizon, into a report of another name
    out = subprocess.run(
        [*ladder, "--rows", "none", "--budgets", "16:4:5", "--name", "horizon",
         "--data-root", str(tmp_path / "data")],
        check=True, cwd=tmp_path, env=env, capture_output=True, text=True,
    )  # fmt: skip
    rows = json.loads((run_dir / "diagnosis" / "horizon.json").read_text())["rows"]
    assert [(r["row"], r["num_samples"], r["horizon"]) for r in rows] == [
        ("(d) learned model, K=16 H=5 replan 4", 16, 5)
    ]
    assert (run_dir / "diagnosis" / "ladder.md").read_text() == report, "left as it was"
    # the learned model's row on problems from the data's layouts, into ladder_data
    subprocess.run(
        [*ladder, "--rows", "d", "--layouts", "data", "--data-root", str(tmp_path / "data")],
        check=True, cwd=tmp_path, env=env, capture_output=True,
    )  # fmt: skip
    data = json.loads((run_dir / "diagnosis" / "ladder_data.json").read_text())
    # row (d), and its fp32 twin where the run's planner imagines in bf16 (AMX / AVX-512 BF16)
    assert data["layouts"] == "data" and [r["row"][:3] for r in data["rows"]] == ["(d)"] * (
        1 + bf16
    )
    assert same_checkout(data["code"])  # the code that computed it, not the run's
    assert "layouts of its data" in (run_dir / "diagnosis" / "ladder_data.md").read_text()
    # other planner settings for every row, recorded in the report
    subprocess.run(
        [*ladder, "--rows", "a", "--episodes", "3", "--planner", "noise_std=1.5", "iterations=2",
         "--name", "std", "--data-root", str(tmp_path / "data")],
        check=True, cwd=tmp_path, env=env, capture_output=True,
    )  # fmt: skip
    std = json.loads((run_dir / "diagnosis" / "std.json").read_text())
    assert std["planner"] == {"noise_std": 1.5, "iterations": 2}
    (only,) = std["rows"]
    assert only["row"].startswith("(a)") and only["row"].endswith(", noise_std=1.5, iterations=2]")
    for bad, says in ((["--budgets", "16:0"], "positive integers"), (["--rows", "e"], "abcd"),
                      (["--name", "../x"], "plain file stem"), (["--planner", "std"], "KEY=VALUE"),
                      (["--planner", "foo=1"], "no setting 'foo'"),
                      (["--planner", "noise_std=-1"], "planner.mppi.noise_std must be > 0")):  # fmt: skip
        refused = subprocess.run([*ladder, *bad], cwd=tmp_path, env=env, capture_output=True,
                                 text=True)  # fmt: skip
        assert refused.returncode == 2 and says in refused.stderr


@pytest.mark.slow
def test_measure_prediction_script_on_a_smoke_run(smoke_run, capsys):
    run_dir, tmp_path = smoke_run
    tool = [sys.executable, str(ROOT / "recipes" / "measure_prediction.py"), str(run_dir)]
    out = subprocess.run(
        [*tool, "--problems", "3", "--candidates", "4", "--data-root", str(tmp_path / "data")],
        check=True, cwd=tmp_path, env=ENV, capture_output=True, text=True,
    )  # fmt: skip
    q = json.loads((run_dir / "diagnosis" / "prediction.json").read_text())
    horizon = json.loads((run_dir / "config.json").read_text())["planner.horizon"]
    assert (q["problems"], q["candidates"], q["horizon"], q["actions"]) == (3, 4, horizon, "data")
    for split in ("train", "eval"):
        assert len(q[split]["error"]) == horizon and 0 <= q[split]["choice_rank"] <= 1
    assert f"| {run_dir} |" in out.stdout and "cost Spearman" in out.stdout
    assert q["eval"]["one_step"]["free"]["count"] > 0 and "free " in out.stdout  # per kind
    sys.path.insert(0, str(ROOT / "recipes"))  # the rest in this process: no interpreter starts
    import measure_prediction

    measure_prediction.main([str(run_dir), "--problems", "2", "--candidates", "2",
                             "--actions", "planner", "--data-root", str(tmp_path / "data")])  # fmt: skip
    planner = json.loads((run_dir / "diagnosis" / "prediction_planner.json").read_text())
    assert planner["actions"].startswith("gaussian std")
    assert same_checkout(q["code"]) and same_checkout(planner["code"])
    for bad, says in ((["--candidates", "1"], "--candidates must be >= 2"),
                      (["--name", "a/b"], "plain file stem"), (["--seed", "-1"], "--seed must be >= 0"),
                      (["--actions", "mppi"], "invalid choice")):  # fmt: skip
        capsys.readouterr()
        with pytest.raises(SystemExit) as refused:
            measure_prediction.main([str(run_dir), *bad])
        assert refused.value.code == 2 and says in capsys.readouterr().err
    with pytest.raises(SystemExit) as missing:
        measure_prediction.main([str(tmp_path / "nowhere")])
    assert missing.value.code == 2 and "error:" in capsys.readouterr().err
