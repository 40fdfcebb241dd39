"""The stochastic Wall experiment: its jobs, records, the hypothesis check, the report
(``torchrl_jepa.experiment.stochastic``) and its recipe (``recipes/sweep_stochastic.py``)."""

import argparse
import json
import math
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import sweep_stochastic as s  # noqa: E402

import torchrl_jepa.experiment.stochastic as st  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def fake_run(root: Path, job: st.Job, success: float, *, scale="table", spearman=0.9, **extra):
    """A finished run's metrics.json where ``job`` would write it."""
    run = job.run_dir(root, scale)
    run.mkdir(parents=True)
    task = {"name": "wb", "layout": "fixed", "noise": job.noise, "door_closed": job.door_closed}
    metrics = {
        "approach": job.approach,
        "seed": job.seed,
        "scale": scale,
        "config": {"task": task, "train": {}},
        "mpc": {"success_rate": success, "episodes": 50, **extra},
        "value_quality": {"spearman": spearman, "spearman_cross": spearman - 0.1},
    }
    (run / "metrics.json").write_text(json.dumps(metrics))
    return run


def test_jobs_name_their_run_dirs_and_compose_to_valid_configs():
    job = st.Job("VF_quasi", door_closed=0.5, expectile=0.9, seed=1)
    assert job.label == "wb-fixed-door_closed0.5"
    assert job.run_dir(Path("out"), "table") == Path(
        "out/wb-fixed-door_closed0.5/VF_quasi/table-tau0.9-seed1"
    )
    assert st.Job("VF", noise=1.0).run_dir(Path("o"), "smoke") == Path(
        "o/wb-fixed-noise1/VF/smoke-seed0"
    )
    assert len(st.noise_jobs([1.0, 2.0], [0])) == 8  # 4 approaches x 2 levels
    assert [(j.approach, j.expectile) for j in st.door_jobs(0.5, [0.6, 0.9])] == [
        ("VF_quasi", 0.6), ("VF_quasi", 0.9), ("pred_VCReg", None)
    ]  # fmt: skip

    from hydra import compose, initialize_config_dir

    from torchrl_jepa.experiment import load_config
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose("offline_vf_jepa", overrides=job.overrides(Path("out"), "table"))
    run = load_config(cfg)
    assert run.task.door_closed == 0.5 and run.task.label == job.label
    assert cfg.train.loss.value.expectile == 0.9 and cfg.seed == 1 and cfg.train.threads == 1


def test_collect_keeps_the_experiments_runs_only(tmp_path):
    fake_run(tmp_path / "out", st.Job("VF", noise=1.0), 0.6)
    fake_run(tmp_path / "table", st.Job("VF"), 1.0)
    fake_run(tmp_path / "table", st.Job("VF", noise=1.0), 0.1)  # also in out/: out/ wins
    fake_run(tmp_path / "out", st.Job("VF_quasi", noise=1.0), 0.5, scale="smoke")  # other scale
    other = fake_run(tmp_path / "table", st.Job("VF", seed=1), 1.0)
    other.rename(other.with_name("table-paper_iqe-seed0"))  # another variant's run
    gen = fake_run(tmp_path / "out", st.Job("VF", seed=2), 0.2)
    gen.rename(gen.with_name("generalize-seed2"))  # another experiment's run at scale=table
    ws = fake_run(tmp_path / "table", st.Job("pred_VCReg"), 0.3)
    meta = json.loads((ws / "metrics.json").read_text())
    meta["config"]["task"]["name"] = "ws"
    (ws / "metrics.json").write_text(json.dumps(meta))
    (tmp_path / "out" / "broken-seed0").mkdir()
    (tmp_path / "out" / "broken-seed0" / "metrics.json").write_text("{")
    records = st.collect([tmp_path / "out", tmp_path / "table"], "table")
    assert sorted((r["approach"], r["noise"], r["success"]) for r in records) == [
        ("VF", 0.0, 1.0), ("VF", 1.0, 0.6)
    ]  # fmt: skip


def test_separating_level_is_where_the_drops_differ_most(tmp_path):
    clean = (1.0, 1.0, 0.6, 1.0)  # pred_VCReg is already behind at sigma = 0
    # sigma 1: the successes are the furthest apart (0.4) but every drop is 0; sigma 2: drops
    # 0.6, 0.5, 0.0, 0.3: the approaches' robustness differs
    rates = {1.0: clean, 2.0: (0.4, 0.5, 0.6, 0.7)}
    for approach, rate in zip(st.APPROACHES, clean, strict=True):
        fake_run(tmp_path, st.Job(approach), rate)
    for level, by_approach in rates.items():
        for approach, rate in zip(st.APPROACHES, by_approach, strict=True):
            fake_run(tmp_path, st.Job(approach, noise=level), rate)
    assert st.separating_level(st.collect([tmp_path], "table")) == 2.0
    fake_run(tmp_path, st.Job("VF", noise=3.0), 0.0)  # a level not every approach has run
    assert st.separating_level(st.collect([tmp_path], "table")) == 2.0
    fake_run(tmp_path, st.Job("VF", noise=2.0, seed=1), 1.0)  # the drop reads seed 0 at sigma
    assert st.separating_level(st.collect([tmp_path], "table")) == 2.0
    assert st.separating_level([]) is None
    no_clean = [r for r in st.collect([tmp_path], "table") if r["noise"] > 0]
    assert st.separating_level(no_clean) is None  # no drop without the sigma = 0 cells


def test_the_difference_of_drops_and_its_z():
    runs = lambda rate, n=1: [{"success": rate, "episodes": 50}] * n  # noqa: E731
    gap, z = st.difference_of_drops_z((runs(0.9, 3), runs(0.3)), (runs(0.9, 3), runs(0.86)))
    assert gap == pytest.approx(0.6 - 0.04)
    var = 0.9 * 0.1 / 150 + 0.3 * 0.7 / 50 + 0.9 * 0.1 / 150 + 0.86 * 0.14 / 50
    assert z == pytest.approx(gap / math.sqrt(var))
    assert st.difference_of_drops_z((runs(1.0), runs(1.0)), (runs(0.0), runs(0.0))) == (0.0, 0.0)


def test_the_hypothesis_verdicts_and_the_report(tmp_path):
    for approach in st.APPROACHES:
        for seed in range(3):
            fake_run(tmp_path, st.Job(approach, seed=seed), 0.96)
    for approach, rate in zip(st.APPROACHES, (0.3, 0.36, 0.9, 0.88), strict=True):
        fake_run(tmp_path, st.Job(approach, noise=2.0), rate)  # IQL breaks, prediction holds
    for approach in st.APPROACHES:
        fake_run(tmp_path, st.Job(approach, noise=1.0), 0.94)  # nobody breaks
    door = fake_run(tmp_path, st.Job("VF_quasi", door_closed=0.5, expectile=0.9), 0.5,
                    success_rate_solvable=0.8)  # fmt: skip
    meta = json.loads((door / "metrics.json").read_text())
    meta["value_quality"].update(cross_ratio=1.05, cross_ratio_expected=1.6)
    (door / "metrics.json").write_text(json.dumps(meta))
    records = st.collect([tmp_path], "table")
    gaps = {(g["noise"], g["iql"], g["prediction"]): g for g in st.robustness_gaps(records)}
    assert len(gaps) == 2 * 2 * 2
    assert gaps[(2.0, "VF", "pred_VCReg")]["verdict"] == "supports the hypothesis"
    assert gaps[(1.0, "VF_quasi", "Regressive")]["verdict"] == "within noise"

    md = st.write_markdown(records, tmp_path / "res" / "stochastic.md", "table").read_text()
    assert "| VF | 0.96 [" in md and "3 seeds" in md and "σ = 2" in md
    assert "VF vs pred_VCReg: gap +0.60" in md and "supports the hypothesis" in md
    assert "| VF_quasi | 0.9 | 0.5 | 0.50 [" in md and "0.800" in md  # the door variant
    assert "VF_quasi, τ 0.9: cross ratio 1.05, nearer the optimistic value's (1 against 1.60)" in md
    png = st.plot(records, tmp_path / "res" / "stochastic.png")
    assert png.read_bytes()[:8] == PNG
    ceiling = [{"noise": x, "planner": "mean path", "success": 1.0 - x / 10} for x in (0.0, 2.0)]
    assert st.plot(records, tmp_path / "res" / "c.png", ceiling).read_bytes()[:8] == PNG
    empty = st.write_markdown([], tmp_path / "res" / "empty.md", "table").read_text()
    assert "No finished run yet." in empty and "Not run yet." in empty
    assert st.plot([], tmp_path / "res" / "empty.png").read_bytes()[:8] == PNG


def test_main_dry_run_and_bad_arguments(tmp_path, capsys):
    s.main(["--dry-run", "--outputs", str(tmp_path / "o"), "--table-runs", str(tmp_path / "t")])
    out = capsys.readouterr().out
    assert "8 runs, 0 finished, 8 to run" in out and "task.noise=2 " in out
    assert not (tmp_path / "o").exists()
    with pytest.raises(SystemExit, match="stage seeds needs"):
        s.main(
            ["--stage", "seeds", "--outputs", str(tmp_path / "o"), "--table-runs", str(tmp_path)]
        )
    for bad in (["--noise", "0"], ["--door", "1.5"], ["--expectiles", "1.0"]):
        with pytest.raises(SystemExit):
            s.main(["--dry-run", *bad])
        assert "must be" in capsys.readouterr().err


def test_a_real_noisy_run_lands_where_the_report_reads_it(tmp_path):
    """One smoke-scale run of the sweep's overrides (σ = 1), collected back as its record."""
    args = argparse.Namespace(
        outputs=tmp_path / "out", scale="smoke", jobs=1, dry_run=False,
        extra=[f"data.root={tmp_path / 'data'}", "eval.plots=false"],
    )  # fmt: skip
    s.launch([st.Job("VF", noise=1.0)], args)
    (record,) = st.collect([tmp_path / "out"], "smoke")
    assert (record["approach"], record["noise"], record["door_closed"]) == ("VF", 1.0, 0.0)
    assert 0 <= record["success"] <= 1 and record["episodes"] > 0
    assert list((tmp_path / "data").iterdir())[0].name.startswith("wb-fixed-noise1")


def test_the_ceiling_stage_plans_with_the_true_dynamics_and_lands_in_the_report(tmp_path):
    rows = s.ceiling([1.0], "table", episodes=2)  # the table's planner: smoke's is too small
    assert [(r["noise"], r["planner"]) for r in rows] == [
        (0.0, "mean path"), (1.0, "mean path"), (1.0, "expected cost")
    ]  # fmt: skip
    assert all(0 <= r["success"] <= 1 and r["episodes"] == 2 for r in rows)
    assert rows[0]["success"] == 1.0  # the deterministic oracle reaches its goals
    md = st.write_markdown([], tmp_path / "stochastic.md", "table", rows).read_text()
    assert "## The planner's ceiling" in md and "| 1 | expected cost |" in md


def test_success_over_the_ceiling_reads_the_expected_cost_planner_first(tmp_path):
    rows = [
        {"noise": 0.0, "planner": "mean path", "success": 1.0},
        {"noise": 2.0, "planner": "mean path", "success": 0.9},
        {"noise": 2.0, "planner": "expected cost", "success": 0.8},
    ]
    assert st.ceiling_of(rows, 2.0) == 0.8 and st.ceiling_of(rows, 1.0) is None
    fake_run(tmp_path, st.Job("VF"), 0.98)
    fake_run(tmp_path, st.Job("VF", noise=2.0), 0.76)
    fake_run(tmp_path, st.Job("VF", noise=1.0), 0.9)  # no ceiling at sigma 1: no column
    lines = st.ceiling_share_lines(st.collect([tmp_path], "table"), rows)
    assert "| approach | σ = 0 | σ = 2 |" in lines
    assert "| VF | 0.98 | 0.95 |" in lines and "| Regressive | – | – |" in lines
    assert st.ceiling_share_lines(st.collect([tmp_path], "table"), None) == []


def test_the_door_hypothesis_reads_the_solvable_episodes_against_each_door_open_cell(tmp_path):
    fake_run(tmp_path, st.Job("VF_quasi"), 1.0)
    fake_run(tmp_path, st.Job("pred_VCReg"), 0.6)
    door = dict(door_closed=0.5)
    fake_run(tmp_path, st.Job("VF_quasi", expectile=0.9, **door), 0.4,
             success_rate_solvable=0.8, solvable_fraction=0.5)  # fmt: skip
    fake_run(tmp_path, st.Job("pred_VCReg", **door), 0.3,
             success_rate_solvable=0.6, solvable_fraction=0.5)  # fmt: skip
    (gap,) = st.door_gaps(st.collect([tmp_path], "table"))
    assert (gap["iql"], gap["expectile"], gap["prediction"]) == ("VF_quasi", 0.9, "pred_VCReg")
    assert gap["gap"] == pytest.approx((1.0 - 0.8) - (0.6 - 0.6))  # 25 solvable episodes each
    var = 0.0 + 0.8 * 0.2 / 25 + 0.6 * 0.4 / 50 + 0.6 * 0.4 / 25
    assert gap["z"] == pytest.approx(gap["gap"] / math.sqrt(var))
    md = st.write_markdown(st.collect([tmp_path], "table"), tmp_path / "s.md", "table").read_text()
    assert "- p 0.5: VF_quasi (τ 0.9) vs pred_VCReg: gap +0.20" in md


def test_a_gap_made_by_the_prediction_based_ones_gain_says_so(tmp_path):
    for seed in range(3):
        fake_run(tmp_path, st.Job("VF", seed=seed), 0.96)
        fake_run(tmp_path, st.Job("pred_VCReg", seed=seed), 0.5)
    fake_run(tmp_path, st.Job("VF", noise=2.0), 0.96)  # IQL loses nothing
    fake_run(tmp_path, st.Job("pred_VCReg", noise=2.0), 0.9)  # the noise helps the other
    (gap,) = st.robustness_gaps(st.collect([tmp_path], "table"))
    assert gap["gap"] == pytest.approx(0.4)
    assert gap["verdict"] == "supports the hypothesis; pred_VCReg gains with the noise (+0.40)"


def test_a_hidden_door_leaves_every_expectile_near_the_optimistic_value():
    # the door variant's premise, exactly on a corridor: a value over positions meets a door
    # closed for half the episodes (unseen) as a fresh chance at every attempt, at any τ
    for tau in (0.6, 0.9):
        ratio, hidden = st.corridor_cross_ratios(tau, 0.5)
        assert 1.0 <= ratio < 1.2 and hidden > 3.0  # the hidden door's expected cost: 3.2x
    assert st.corridor_cross_ratios(0.99, 0.5)[0] < st.corridor_cross_ratios(0.9, 0.5)[0] < 1.05
    ratio, hidden = st.corridor_cross_ratios(0.9, 0.0)  # an open door: no cross-door cost
    assert hidden == 1.0 and ratio == pytest.approx(1.0, abs=0.02)
    ratio, hidden = st.corridor_cross_ratios(0.9, 1.0)  # a door always closed: the value sees it
    assert ratio > 3.0 and hidden > 3.0
