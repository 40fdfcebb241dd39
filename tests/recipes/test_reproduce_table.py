"""Table 2 from one command: rendering from fake runs, the skip-finished logic, the dry run and the
launcher configs (no training here)."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "recipes" / "reproduce_table.py"
RECIPE = ROOT / "recipes" / "offline_vf_jepa.py"
CONFIG_DIR = str(ROOT / "recipes" / "config")
sys.path.insert(0, str(ROOT / "recipes"))

import reproduce_table as rt  # noqa: E402

from torchrl_jepa.approaches import APPROACHES  # noqa: E402
from torchrl_jepa.experiment.config import ConfigError, stored_config  # noqa: E402
from torchrl_jepa.experiment.table import (  # noqa: E402
    APPROACH_ORDER,
    PAPER_TABLE2,
    collect,
    finished,
    format_cell,
    run_dir_for,
    write_table,
)
from torchrl_jepa.experiment.table.claims import _verdict  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def fake_run(
    outputs,
    task,
    approach,
    seed,
    success,
    spearman=None,
    scale="cpu",
    config=None,
    variant=None,
    **budget,
):
    """A finished run's metrics.json, as the recipe writes it (the fields the table reads);
    ``task`` is a table column (``wb``, ``wb-random``)."""
    run_dir = run_dir_for(outputs, task, approach, scale, seed, variant)
    run_dir.mkdir(parents=True, exist_ok=True)
    metrics = {
        "task": task.split("-")[0],
        "layout": None if task == "maze" else ("random" if task.endswith("random") else "fixed"),
        "approach": approach,
        "scale": scale,
        "seed": seed,
        "mpc": {"success_rate": success, "episodes": 200 if task != "maze" else 80},
        "value_quality": {} if spearman is None else {"spearman": spearman, "pearson": 0.5},
        "budget": {
            "num_trajectories": 1000,
            "encoder": "big",
            "train_steps": 2000,
            "batch_size": 64,
            "planner": "K=500 H=64 I=1 replan every 2",
            **budget,
        },
        "seconds": {"data": 10.0, "train": 3000.0, "eval": 590.0},
        "config": config or {},
    }
    (run_dir / "metrics.json").write_text(json.dumps(metrics))
    return run_dir


def table_rows(text):
    """``{approach: line}`` of the main table of a rendered table2.md (its first table)."""
    lines = text.split("\n\n| Approach", 1)[1].split("\n\n", 1)[0].splitlines()
    return {line.split(" | ")[0][2:]: line for line in lines if line.startswith("| ")}


def _compose_table(*overrides):
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):
        return compose(config_name="reproduce_table", overrides=list(overrides))


def test_table1_order_paper_numbers_and_defaults():
    assert APPROACH_ORDER == tuple(APPROACHES)[:10]  # Table 1 order
    assert list(PAPER_TABLE2) == list(APPROACH_ORDER)
    assert PAPER_TABLE2["VF_quasi"] == {"ws": 0.71, "wb": 0.96, "maze": 0.63}
    assert PAPER_TABLE2["pred_EMA"] == {"ws": 0.46, "wb": 0.43, "maze": 0.04}
    cfg = _compose_table()
    assert list(cfg.approaches) == list(APPROACH_ORDER)
    assert list(cfg.tasks) == ["ws", "wb", "maze"] and cfg.seeds == 3
    assert cfg.scale.scale_name == "table" and cfg.launcher.name == "basic" and cfg.jobs == 2
    assert (cfg.outputs, cfg.results, cfg.dry_run, cfg.render_only) == (
        "outputs",
        "results",
        False,
        False,
    )
    assert _compose_table("scale=smoke").scale.scale_name == "smoke"


def test_table_renders_from_fake_finished_runs(tmp_path):
    outputs, results = tmp_path / "outputs", tmp_path / "results"
    for seed, (success, rho) in enumerate([(0.5, 0.8), (0.6, 0.9), (0.7, 1.0)]):
        fake_run(outputs, "wb", "VF", seed, success, rho)
    fake_run(outputs, "wb", "VF_quasi", 0, 0.9, 0.5)
    fake_run(outputs, "wb", "VF_quasi", 1, 1.0, 0.7)
    broken = run_dir_for(outputs, "wb", "VF_quasi", "cpu", 2)  # truncated: not finished
    broken.mkdir(parents=True)
    (broken / "metrics.json").write_text('{"mpc": {"success_rate": 0.')
    fake_run(outputs, "maze", "VF", 0, 0.25, train_steps=1000)
    fake_run(outputs, "wb", "VF", 3, 0.0, 0.0)  # a seed not asked for: ignored
    fake_run(outputs, "wb", "pred_VCReg", 0, 0.3, 0.1, scale="smoke")  # another scale: ignored

    approaches, tasks = ["pred_VCReg", "VF", "VF_quasi"], ["wb", "maze"]
    md, png, table = write_table(outputs, results, tasks, approaches, [0, 1, 2], "cpu")
    text = md.read_text()
    rows = table_rows(text)
    # pooled: VF on WB 360 of 600 episodes, Wilson [0.560, 0.638]; Maze 20 of 80: [0.168, 0.355]
    assert rows["VF"] == (
        "| VF | 0.600 ± 0.100 [0.56, 0.64] (3 seeds) · paper 0.94 · Spearman 0.90"
        " | 0.250 ± n/a [0.17, 0.35] (1/3 seeds) · paper 0.49 |"
    )
    assert rows["VF_quasi"] == (
        "| VF_quasi | 0.950 ± 0.071 [0.92, 0.97] (2/3 seeds) · paper 0.96 · Spearman 0.60"
        " | not run · paper 0.63 |"
    )
    assert rows["pred_VCReg"] == "| pred_VCReg | not run · paper 0.89 | not run · paper 0.54 |"
    lines = text.splitlines()
    assert lines.index(rows["pred_VCReg"]) < lines.index(rows["VF"]) < lines.index(rows["VF_quasi"])
    assert "| Approach | WB | Maze |" in text
    assert "6/18 runs finished" in text
    assert (
        "Runs finished per column: WB 5/9 (seed 0: 2 of 3, all but pred_VCReg; seed 1: 2 of 3,"
        " all but pred_VCReg; seed 2: 1 of 3, VF) · Maze 1/9 (seed 0: 1 of 3, VF; seed 1: none;"
        " seed 2: none)." in text
    )
    # the budget, from the runs' metrics
    assert (
        "| WB | 5 | fixed | cpu | 1000 | big | 2000 | 64 | 200 | K=500 H=64 I=1 replan every 2 |"
        in text
    )
    assert "| Maze | 1 | - | cpu | 1000 | big | 1000 | 64 | 80 |" in text
    assert "1.0 h per run" in text
    # every counted run, with its own interval and wall-clock
    assert "| VF | WB | 2 | 0.70 of 200 | 1.00 | 50.0 min + 9.8 min = 1.0 h |" in text
    assert "| VF | Maze | 0 | 0.25 of 80 | - |" in text
    assert "## Machine" in text and "CPU cores available" in text and "torch " in text
    assert table.cells["VF", "wb"].success == [0.5, 0.6, 0.7]
    assert png.read_bytes()[:8] == PNG
    assert sorted(p.name for p in results.iterdir()) == ["table2.md", "table2.png"]  # no temp


def test_kendall_tau_against_hand_computed_cases():
    from torchrl_jepa.experiment.table import kendall_tau

    assert kendall_tau([1, 2, 3, 4], [1, 3, 2, 4]) == pytest.approx(4 / 6)  # 5 - 1 of 6 pairs
    assert kendall_tau([1, 2, 3], [3, 2, 1]) == -1.0
    # tau-b with one tie in each: C = 4, D = 0, 5 untied pairs in each -> 4 / sqrt(5 * 5)
    assert kendall_tau([1, 2, 2, 3], [1, 2, 3, 3]) == pytest.approx(0.8)
    with pytest.raises(ValueError, match="paired sequences, got lengths 2 and 3"):
        kendall_tau([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="constant"):
        kendall_tau([1, 1, 1], [1, 2, 3])


def test_a_cell_run_at_other_settings_is_left_out_and_named(tmp_path):
    outputs, results = tmp_path / "outputs", tmp_path / "results"
    table = {"train": {"steps": 300, "predictor_steps": 1500, "threads": 1}, "seed": 0}

    def expected(task, approach, seed):
        return {**table, "seed": seed, "approach": {"name": approach}}

    def config(seed, **train):
        return {**expected("wb", "VF", seed), "train": {**table["train"], **train}}

    fake_run(outputs, "wb", "VF", 0, 0.9, 0.9, config=config(0))
    fake_run(outputs, "wb", "VF", 1, 0.8, 0.9, config=config(1, threads=2))  # ignored key
    fake_run(outputs, "wb", "VF", 2, 0.1, 0.5, config=config(2, predictor_steps=300))
    fake_run(outputs, "wb", "VF_quasi", 0, 0.5, 0.5)  # no config stored
    md, _, table = write_table(outputs, results, ["wb"], ["VF", "VF_quasi"], [0, 1, 2], "cpu",
                               expected=expected)  # fmt: skip
    cells = table.cells
    assert sorted(cells["VF", "wb"].runs) == [0, 1]
    assert cells["VF", "wb"].off_settings == {2: ["train.predictor_steps: 300 -> 1500"]}
    assert cells["VF_quasi", "wb"].n == 0
    text = md.read_text()
    assert "| VF | 0.850 ± 0.071 [0.81, 0.88] (2/3 seeds)" in text
    assert "## Runs left out (not at the table's settings" in text
    assert "- VF / wb seed 2: train.predictor_steps: 300 -> 1500" in text
    assert "- VF_quasi / wb seed 0: config: (none stored)" in text
    # without `expected`, every finished run counts (as before)
    assert collect(outputs, ["wb"], ["VF"], [0, 1, 2], "cpu")["VF", "wb"].n == 3


def test_the_ordering_section_compares_with_the_paper(tmp_path):
    outputs, results = tmp_path / "outputs", tmp_path / "results"
    # the paper on WB: VF_quasi 0.96 > VF 0.94 > pred_VCReg 0.89
    for approach, success in (("VF_quasi", 0.5), ("VF", 0.9), ("pred_VCReg", 0.1)):
        fake_run(outputs, "wb", approach, 0, success, 0.5)
    md, _, _ = write_table(outputs, results, ["wb"], ["pred_VCReg", "VF", "VF_quasi"], [0], "cpu")
    # pairs (paper, measured): (0.89, 0.1), (0.94, 0.9), (0.96, 0.5): C = 2, D = 1 -> +0.33
    assert "| WB | 3 | +0.33 |" in md.read_text()


def test_the_papers_claims_are_checked_per_column(tmp_path):
    outputs, results = tmp_path / "outputs", tmp_path / "results"
    for approach, success in (
        ("VF_quasi", 0.9),
        ("VF", 0.8),
        ("VF_VCReg", 0.85),
        ("VF_pred", 0.7),
        ("VF_VCReg_pred", 0.6),
    ):
        fake_run(outputs, "wb", approach, 0, success, 0.5)
    fake_run(outputs, "ws", "VF_quasi", 0, 0.2, 0.5)
    fake_run(outputs, "ws", "VF", 0, 0.3, 0.5)
    fake_run(outputs, "maze", "VF_quasi", 0, 0.5)
    fake_run(outputs, "maze", "VF", 0, 0.5)
    columns = ["ws", "wb", "maze"]
    md, _, _ = write_table(outputs, results, columns, list(APPROACH_ORDER), [0], "cpu")
    rows = {line.split(" | ")[0][2:]: line for line in md.read_text().splitlines()}
    assert rows["VF_quasi outperforms VF"] == (
        "| VF_quasi outperforms VF | fails: VF_quasi 0.20 < VF 0.30 (z -2.3)"
        " | holds: VF_quasi 0.90 > VF 0.80 (z +2.8)"
        " | tied, within noise: VF_quasi 0.50 = VF 0.50 (z +0.0) |"
    )
    assert rows["VCReg with L_VF hurts planning"].endswith(
        "| not measured | fails, within noise: VF 0.80 < VF_VCReg 0.85 (z -1.3);"
        " VF_pred 0.70 > VF_VCReg_pred 0.60 (z +2.1) | not measured |"
    )
    # one comparison beyond noise against a claim refutes it; a claim holds beyond noise only
    # when every comparison is
    assert _verdict([(-1, False), (-1, True), (1, True)]) == "fails"
    assert _verdict([(-1, False), (1, True)]) == "fails, within noise"
    assert _verdict([(1, True), (1, False)]) == "holds, within noise"
    assert _verdict([(1, True), (1, True)]) == "holds"
    assert _verdict([(0, True), (1, True)]) == "tied, within noise"
    # VF_quasi against the best of the other nine: undecided while one of them is not run
    assert rows["VF_quasi is the best of the ten approaches"].endswith(
        "| not measured | not measured | not measured |"
    )
    assert (  # across columns: per approach measured in both
        "- the results on WB are better than on WS (WB vs WS): holds for 2 of 2 approaches,"
        " 2 of them beyond noise (VF 0.80 > 0.30; VF_quasi 0.90 > 0.20)"
    ) in md.read_text()
    # a comparison with an unmeasured side is never decided
    assert (
        rows["L_pred on the encoder with L_VF is worse than L_VF alone"].count("not measured") == 3
    )


def fake_ladder(run_dir, successes, episodes=50):
    """A ``diagnosis/ladder.json`` as diagnose_planning.py writes it: rows (a)-(d) at the run's
    budget, then an extra (d) row at another budget."""
    names = ("(a) true", "(b) optimal", "(c) learned distance", "(d) learned predictor")
    rows = [
        {"row": f"{name} [K=200]", "success": k / episodes, "episodes": episodes, "ci95": [0, 1]}
        for name, k in zip(names, successes, strict=True)
    ]
    rows.append({"row": "(d) learned model, K=500", "success": 0.0, "episodes": episodes})
    (run_dir / "diagnosis").mkdir()
    (run_dir / "diagnosis" / "ladder.json").write_text(json.dumps({"rows": rows}))


def test_ladders_are_shown_with_the_part_they_point_at(tmp_path):
    from torchrl_jepa.experiment.table import Cell, collect_table, render_markdown

    outputs = tmp_path / "outputs"
    # VF_quasi: 50 / 48 / 47 / 30 of 50 -> the predictor's drop (0.94 -> 0.60, z 4.0)
    fake_ladder(fake_run(outputs, "wb", "VF_quasi", 0, 0.6, 0.9), (50, 48, 47, 30))
    # VF: a flat ladder -> no drop reaches z 1.96
    fake_ladder(fake_run(outputs, "wb", "VF", 0, 0.9, 0.9), (50, 49, 47, 46))
    fake_ladder(fake_run(outputs, "wb", "Regressive", 0, 1.0, 0.9), (50, 50, 50, 50))
    # pred_VCReg: an incomplete ladder (a crash before row (d)) is not shown
    run_dir = fake_run(outputs, "wb", "pred_VCReg", 0, 0.5, 0.5)
    (run_dir / "diagnosis").mkdir()
    (run_dir / "diagnosis" / "ladder.json").write_text(
        json.dumps({"rows": [{"row": "(a) true", "success": 1.0, "episodes": 50}]})
    )
    approaches = ["Regressive", "pred_VCReg", "VF", "VF_quasi"]
    table = collect_table(outputs, ["wb"], approaches, [0], "cpu")
    assert set(table.cells["VF_quasi", "wb"].ladders) == {0}
    assert table.cells["pred_VCReg", "wb"].ladders == {}
    # a ladder whose rows do not say how many episodes they had cannot be judged: left out
    from torchrl_jepa.experiment.table import load_ladder

    bad = fake_run(tmp_path / "bad", "wb", "VF", 0, 0.9, 0.9)
    fake_ladder(bad, (50, 50, 50, 50))
    rows = json.loads((bad / "diagnosis" / "ladder.json").read_text())["rows"]
    del rows[2]["episodes"]
    (bad / "diagnosis" / "ladder.json").write_text(json.dumps({"rows": rows}))
    assert load_ladder(bad) is None and load_ladder(run_dir_for(outputs, "wb", "VF", "cpu", 0))
    rows = {
        line.split(" | ")[0][2:]: line
        for line in render_markdown(table)
        .split("## Attribution ladders")[1]
        .split("\n## ")[0]
        .splitlines()
        if line.startswith("| ") and " | WB | " in line
    }
    assert set(rows) == {"Regressive", "VF", "VF_quasi"}
    assert rows["Regressive"].endswith("| no drop |")
    assert rows["VF_quasi"].startswith("| VF_quasi | WB | 0 | 1.00 [0.00, 1.00] | 0.96 [")
    assert rows["VF_quasi"].endswith("| the learned predictor (−0.34, z 4.0) |")
    assert "| no drop beyond noise (largest: the learned distance, −0.04, z 1.0) |" in rows["VF"]
    assert Cell("wb", "VF", (0,)).ladders == {}


def test_two_proportion_z_against_a_hand_computed_case():
    from torchrl_jepa.metrics import two_proportion_z

    # 47/50 vs 30/50: p = 0.77, se = sqrt(0.77 * 0.23 * 0.04) = 0.08417, z = 0.34 / 0.08417
    assert two_proportion_z(47, 50, 30, 50) == pytest.approx(4.0395, abs=1e-3)
    assert two_proportion_z(50, 50, 50, 50) == 0.0
    with pytest.raises(ValueError, match="episodes on both sides"):
        two_proportion_z(1, 0, 1, 2)


def test_the_best_approach_claim_compares_with_the_best_of_the_other_nine(tmp_path):
    outputs, results = tmp_path / "outputs", tmp_path / "results"
    for i, approach in enumerate(APPROACH_ORDER):  # VF_VCReg_pred (the last) is the best
        fake_run(outputs, "wb", approach, 0, 0.05 * (i + 1), 0.5)
    md, _, _ = write_table(outputs, results, ["wb"], list(APPROACH_ORDER), [0], "cpu")
    row = next(
        line
        for line in md.read_text().splitlines()
        if line.startswith("| VF_quasi is the best of the ten approaches |")
    )
    assert row.endswith("| fails: VF_quasi 0.35 < best VF_VCReg_pred 0.50 (z -3.0) |")
    assert "the results on WB are better than on WS" not in md.read_text()  # WS not asked


def test_the_runs_say_which_machine_made_them(tmp_path):
    from torchrl_jepa.experiment.table import collect_table, render_markdown

    outputs = tmp_path / "outputs"
    machine = {"device": "cpu (AMD EPYC, 1 threads)", "cpu": "AMD EPYC", "isa": "AVX2",
               "cores": 2, "torch": "2.13.0+cpu"}  # fmt: skip
    for seed in (0, 1):
        run_dir = fake_run(outputs, "wb", "VF", seed, 0.9, 0.9)
        metrics = json.loads((run_dir / "metrics.json").read_text())
        (run_dir / "metrics.json").write_text(json.dumps({**metrics, "machine": machine}))
    fake_run(outputs, "wb", "VF", 2, 0.8, 0.9)  # from before machines were recorded
    text = render_markdown(collect_table(outputs, ["wb"], ["VF"], [0, 1, 2], "cpu"), "here")
    runs = [line for line in text.splitlines() if line.startswith("| VF | WB | ")]
    assert [line.rsplit(" | ", 1)[1] for line in runs] == ["AMD EPYC (AVX2) |"] * 2 + [
        "not recorded |"
    ]
    assert "Rendered on: here." in text
    assert "The runs: AMD EPYC (AVX2) (2 runs); not recorded (1 run)." in text


def test_cell_formats_and_an_empty_table(tmp_path):
    from torchrl_jepa.experiment.table import Cell, collect_table, render_markdown

    table = collect_table(tmp_path, ["ws"], ["VF"], [0, 1], "cpu")
    text = render_markdown(table, machine="test machine")
    assert "| VF | not run · paper 0.63 |" in text and "0/2 runs finished" in text
    assert "| WS | 0 | - | - | - | - | - | - | - | - |" in text and "test machine" in text

    cell = Cell("ws", "VF_quasi", (0,), {0: {"mpc": {"success_rate": 0.7}, "value_quality": {}}})
    assert format_cell(cell) == "0.700 ± n/a (1 seed) · paper 0.71 · Spearman n/a"
    cell = Cell("maze", "two_level", (0, 1), {})
    assert format_cell(cell) == "not run · paper n/a"


def test_finished_needs_a_parseable_metrics_json(tmp_path):
    assert not finished(tmp_path / "missing")
    cases = {
        "valid": json.dumps({"mpc": {"success_rate": 0.5}}),
        "truncated": '{"mpc": {"success_rate": 0.5',
        "empty": "",
        "not_a_dict": "[1, 2]",
        "no_success_rate": json.dumps({"mpc": {"episodes": 3}}),
        "nan": '{"mpc": {"success_rate": NaN}}',
        "binary": b"\xff\xfe\x00",
    }
    for name, payload in cases.items():
        (tmp_path / name).mkdir()
        path = tmp_path / name / "metrics.json"
        path.write_bytes(payload if isinstance(payload, bytes) else payload.encode())
        assert finished(tmp_path / name) == (name == "valid"), name
    (tmp_path / "no_file").mkdir()  # a run dir with checkpoints but no metrics yet
    assert not finished(tmp_path / "no_file")


def test_pending_jobs_skip_finished_runs_only(tmp_path):
    fake_run(tmp_path, "wb", "VF", 0, 0.5, 0.1)
    fake_run(tmp_path, "wb", "VF", 1, 0.5, 0.1, scale="smoke")  # another scale
    broken = run_dir_for(tmp_path, "wb", "VF", "cpu", 2)
    broken.mkdir(parents=True)
    (broken / "metrics.json").write_text("{")
    pending = rt.pending_jobs(rt.all_jobs(["wb"], ["VF"], [0, 1, 2]), tmp_path, "cpu")
    assert pending == [rt.Job("wb", "VF", 1), rt.Job("wb", "VF", 2)]
    assert rt.pending_jobs(rt.all_jobs(["wb"], ["VF"], [1]), tmp_path, "smoke") == []
    # a variant's and another layout's runs live in their own directories
    fake_run(tmp_path, "wb", "VF", 0, 0.5, 0.1, variant="paper_iqe")
    jobs = [rt.Job("wb", "VF", 0, "paper_iqe"), rt.Job("wb-random", "VF", 0)]
    assert rt.pending_jobs(jobs, tmp_path, "cpu") == [rt.Job("wb-random", "VF", 0)]
    assert (tmp_path / "wb-fixed" / "VF" / "cpu-paper_iqe-seed0" / "metrics.json").exists()


def test_grouping_into_multiruns():
    J = rt.Job
    everything = rt.all_jobs(["ws", "wb"], ["VF", "VF_quasi"], [0, 1, 2])
    assert rt.group_jobs(everything) == [rt.Group(("ws", "wb"), ("VF", "VF_quasi"), (0, 1, 2))]
    # ws all finished; wb: VF seed 2 and VF_quasi seeds 0..2 missing
    pending = [
        J("wb", "VF", 2),
        J("wb", "VF_quasi", 0),
        J("wb", "VF_quasi", 1),
        J("wb", "VF_quasi", 2),
    ]
    # per task: the finished VF seeds 0, 1 are inside (the recipe skips them), ws is not run
    assert rt.group_jobs(pending) == [rt.Group(("wb",), ("VF", "VF_quasi"), (0, 1, 2))]
    exact = rt.group_jobs(pending, "exact")
    assert exact == [rt.Group(("wb",), ("VF",), (2,)), rt.Group(("wb",), ("VF_quasi",), (0, 1, 2))]
    assert sorted(j for g in exact for j in g.jobs) == sorted(pending)
    with pytest.raises(ValueError, match="grouping"):
        rt.group_jobs(pending, "bogus")


def test_options_validation():
    assert rt.seed_list(3) == [0, 1, 2] and rt.seed_list([4, 3, 3]) == [3, 4]
    with pytest.raises(ValueError, match="seeds"):
        rt.seed_list(0)
    assert rt.ordered(["VF_quasi", "VF", "pred_VCReg"], APPROACH_ORDER, "approaches") == [
        "pred_VCReg",
        "VF",
        "VF_quasi",
    ]
    with pytest.raises(ValueError, match="unknown approaches"):
        rt.ordered(["VFquasi"], APPROACH_ORDER, "approaches")
    for bad in (
        "seed=3",
        "run_dir=/x",
        "hydra.launcher.n_jobs=4",
        "+scale=smoke",
        "train.threads=2",
    ):
        with pytest.raises(ValueError, match="reproduce_table sets itself"):
            rt.check_extra([bad])
    rt.check_extra(["data.root=/tmp/x", "eval.plots=false", "train.steps=10"])
    assert (
        rt.override_value("a b,c") == "'a b,c'" and rt.override_value("/x/${seed}") == "/x/${seed}"
    )
    assert rt.override_value(["source env", 3, None]) == "['source env',3,null]"
    assert rt.threads_for({"plugin": "joblib"}, jobs=2, threads_per_job=None, cores=2) == 1
    assert rt.threads_for({"plugin": "joblib"}, jobs=1, threads_per_job=None, cores=2) == 2
    assert rt.threads_for({"plugin": None}, jobs=2, threads_per_job=None, cores=2) == 2
    assert rt.threads_for({"plugin": "joblib"}, jobs=2, threads_per_job=3, cores=2) == 3
    slurm = OmegaConf.to_container(_compose_table("launcher=submitit_slurm").launcher, resolve=True)
    assert rt.threads_for(slurm, jobs=2, threads_per_job=None, cores=2) == 4


def _run(args, timeout=120, full_error=True):
    env = {**os.environ, "OMP_NUM_THREADS": "1", "HYDRA_FULL_ERROR": "1"}
    if not full_error:  # what a user sees: the message alone
        env.pop("HYDRA_FULL_ERROR")
    return subprocess.run(
        [sys.executable, *map(str, args)],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env=env,
    )


def test_dry_run_lists_jobs_and_commands_and_render_only(tmp_path):
    outputs, results, data = tmp_path / "outputs", tmp_path / "results", tmp_path / "data"
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):  # what the table asks
        config = stored_config(
            rt.recipe_config("wb", "VF_quasi", "smoke", ["seed=0", "eval.curve_steps=[]"])
        )
    fake_run(outputs, "wb", "VF_quasi", 0, 0.9, 0.5, scale="smoke", config=config)
    common = [
        SCRIPT,
        "tasks=[wb]",
        "approaches=[VF_quasi,VF,pred_VCReg]",
        "seeds=3",
        "scale=smoke",
        "logger=none",
        f"outputs={outputs}",
        f"results={results}",
        "extra_columns=null",
        "variants=null",
    ]
    extra = f'extra=["data.root={data}","eval.plots=false"]'
    out = _run([*common, "launcher=joblib", extra, "dry_run=true"])
    assert out.returncode == 0, out.stderr
    text = out.stdout
    assert "9 jobs, 1 finished, 8 to run" in text
    assert "to run: task=wb approach=VF_quasi seed=0" not in text
    for job in ["approach=VF_quasi seed=1", "approach=VF seed=0", "approach=pred_VCReg seed=2"]:
        assert f"to run: task=wb {job}" in text
    assert (
        f"dataset wb: {data}/wb-fixed-n16-len64-seed0 (missing: generated before the launch)"
        in text
    )
    commands = [line.strip() for line in text.splitlines() if "offline_vf_jepa.py -m" in line]
    assert len(commands) == 1
    assert commands[0].startswith(
        f"OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 {sys.executable} {RECIPE} -m"
    )
    for part in [
        "task=wb approach=pred_VCReg,VF,VF_quasi seed=0,1,2 scale=smoke logger=none train.threads=1",
        f"'run_dir={outputs}/${{task_attr:label}}/${{approach.name}}/${{scale_name}}-seed${{seed}}'",
        f"hydra.sweep.dir={outputs}/multirun/",
        "hydra/launcher=joblib hydra.launcher.n_jobs=2 hydra.launcher.batch_size=1",
        f"'eval.curve_steps=[]' data.root={data} eval.plots=false",
    ]:
        assert part in commands[0], part
    assert "(9 jobs, 8 to run, 1 finished, skipped by the recipe" in text
    assert "dry run: nothing launched" in text
    assert not data.exists() and not results.exists()
    assert sorted(p.name for p in outputs.iterdir()) == ["wb-fixed"]  # no multirun dir either

    # exact grouping, basic launcher: only the missing runs, 2 threads per run (2 cores here)
    out = _run([*common, "grouping=exact", "prepare_data=false", extra, "dry_run=true"])
    assert out.returncode == 0, out.stderr
    commands = [line for line in out.stdout.splitlines() if "offline_vf_jepa.py -m" in line]
    assert len(commands) == 2 and "hydra/launcher" not in out.stdout
    assert (
        "task=wb approach=pred_VCReg,VF seed=0,1,2 scale=smoke logger=none train.threads=2"
        in commands[0]
    )
    assert "task=wb approach=VF_quasi seed=1,2 " in commands[1]
    assert commands[0].lstrip().startswith("OMP_NUM_THREADS=2 MKL_NUM_THREADS=2 ")

    # render only: the table from what is finished, nothing launched
    out = _run([*common, "render_only=true"])
    assert out.returncode == 0, out.stderr
    text = (results / "table2.md").read_text()
    assert (
        "| VF_quasi | 0.900 ± n/a [0.85, 0.93] (1/3 seeds) · paper 0.96 · Spearman 0.50 |" in text
    )
    assert "| VF | not run · paper 0.94 |" in text and "offline_vf_jepa.py -m" not in out.stdout
    assert (results / "table2.png").read_bytes()[:8] == PNG


class RecordingAxes:
    """The calls a figure makes on a matplotlib axis, by method name."""

    def __init__(self):
        self.calls = {}

    def __getattr__(self, name):
        return lambda *args, **kwargs: self.calls.setdefault(name, []).append((args, kwargs))


def test_the_figure_shows_the_pooled_interval_and_each_seed(tmp_path):
    from torchrl_jepa.experiment.table import collect_table
    from torchrl_jepa.experiment.table.figure import _measured

    outputs = tmp_path / "outputs"
    for seed, success in enumerate((0.5, 0.6, 0.7)):
        fake_run(outputs, "wb", "VF", seed, success, 0.9)
    fake_run(outputs, "wb", "VF_quasi", 0, 0.9, 0.9)
    table = collect_table(outputs, ["wb"], ["VF", "VF_quasi"], [0, 1, 2], "cpu")

    ax = RecordingAxes()
    cell = table.cells["VF", "wb"]
    _measured(ax, 1.0, cell)
    ((args, kwargs),) = ax.calls["bar"]
    assert args[:2] == (1.0, pytest.approx(0.6))
    low, high = cell.pooled_interval  # 360 of 600 episodes pooled: [0.56, 0.64]
    assert kwargs["yerr"] == [[pytest.approx(0.6 - low)], [pytest.approx(high - 0.6)]]
    (xs, ys), _ = ax.calls["scatter"][0]
    assert ys == [0.5, 0.6, 0.7] and len(set(xs)) == 3  # a dot per seed, side by side
    assert "text" not in ax.calls  # every seed asked is in

    ax = RecordingAxes()
    _measured(ax, 0.0, table.cells["VF_quasi", "wb"])
    assert "scatter" not in ax.calls  # one seed: the bar is that seed
    ((args, _),) = ax.calls["text"]
    assert args[2] == "1/3"


def test_columns_name_a_task_and_its_layout_mode():
    from torchrl_jepa.experiment.table import column_label, is_paper_protocol, parse_column

    assert parse_column("wb") == ("wb", None) and parse_column("wb-random") == ("wb", "random")
    assert parse_column("maze") == ("maze", None)
    assert column_label("wb-random") == "WB (random layouts)" and column_label("maze") == "Maze"
    assert is_paper_protocol("wb-fixed") and is_paper_protocol("ws")
    assert not is_paper_protocol("wb-random")
    for bad in ("wb-rand", "maze-random", "pointmaze"):
        with pytest.raises(ValueError, match=f"unknown table column '{bad}'"):
            parse_column(bad)
    assert rt.ordered_columns(["wb-random", "maze", "wb", "ws"]) == [
        "ws",
        "wb",
        "wb-random",
        "maze",
    ]
    assert rt.ordered_columns(["maze", "wb"], layout="random") == ["wb-random", "maze"]
    with pytest.raises(ValueError, match="unknown table column 'wb-spiral'"):
        rt.ordered_columns(["wb"], layout="spiral")
    # extra columns and variants on the tasks and approaches asked only
    extra = rt.extra_columns_asked({"wb-random": ["VF", "VF_quasi"]}, ["wb"], ["VF_quasi"])
    assert extra == {"wb-random": ["VF_quasi"]}
    assert rt.extra_columns_asked({"wb-random": ["VF"]}, ["ws"], ["VF"]) == {}
    spec = {"approach": "VF_quasi", "columns": ["wb", "ws"], "seeds": 2, "overrides": ["a=1"]}
    (variant,) = rt.variants_asked({"v": spec}, ["wb"], ["VF_quasi"])
    assert (variant.columns, variant.seeds, variant.overrides) == (("wb",), (0, 1), ("a=1",))
    assert variant.label == "VF_quasi (v)"
    assert rt.variants_asked({"v": spec}, ["wb"], ["VF"]) == []
    with pytest.raises(ValueError, match=r"variants.v.overrides='seed=3' sets 'seed'"):
        rt.variants_asked({"v": {**spec, "overrides": ["seed=3"]}}, ["wb"], ["VF_quasi"])
    with pytest.raises(ValueError, match="needs 'approach' and takes"):
        rt.variants_asked({"v": {"approch": "VF"}}, ["wb"], ["VF"])
    with pytest.raises(ValueError, match="variant name must be letters"):
        rt.Variant("a-b", "VF", "x", ("wb",), (0,))


def test_layouts_and_variants_get_multiruns_of_their_own():
    J = rt.Job
    jobs = [J("wb", "VF", 0), J("wb-random", "VF", 0), J("wb-random", "VF_quasi", 0),
            J("wb", "VF_quasi", 0, "paper_iqe"), J("wb", "VF_quasi", 1, "paper_iqe")]  # fmt: skip
    paper_iqe = rt.Variant(
        "paper_iqe", "VF_quasi", "x", ("wb",), (0, 1), ("train.loss.value.gamma=0.93",)
    )
    groups = rt.group_jobs(jobs, variants=[paper_iqe])
    assert groups == [
        rt.Group(("wb",), ("VF",), (0,)),
        rt.Group(("wb",), ("VF", "VF_quasi"), (0,), layout="random",
                 overrides=("task.layout=random",)),
        rt.Group(("wb",), ("VF_quasi",), (0, 1), variant="paper_iqe",
                 overrides=("train.loss.value.gamma=0.93",)),
    ]  # fmt: skip
    assert sorted(j for g in groups for j in g.jobs) == sorted(jobs)
    command = rt.build_command(groups[2], scale="table", outputs="/o", threads=1, logger="none",
                               launcher=[], extra=["x=1"], sweep_dir="/o/m")  # fmt: skip
    assert "run_dir=/o/${task_attr:label}/${approach.name}/${scale_name}-paper_iqe-seed${seed}" in (
        command
    )
    assert command[-2:] == ["train.loss.value.gamma=0.93", "x=1"]


def test_extra_columns_and_variants_are_shown_apart_from_the_cells(tmp_path):
    from torchrl_jepa.experiment.table import Variant

    outputs, results = tmp_path / "outputs", tmp_path / "results"
    fake_run(outputs, "wb", "VF_quasi", 0, 0.9, 0.8)
    fake_run(outputs, "wb-random", "VF_quasi", 0, 0.4, 0.6)
    fake_run(outputs, "wb", "VF_quasi", 0, 0.5, 0.5, variant="paper_iqe")
    fake_run(outputs, "wb", "VF_quasi", 1, 0.7, 0.5, variant="paper_iqe")
    fake_run(outputs, "wb", "VF_quasi", 2, 0.1, 0.5, variant="paper_iqe",
             config={"train": {"gamma": 0.98}, "seed": 2})  # fmt: skip
    paper_iqe = Variant("paper_iqe", "VF_quasi", "VF_quasi at the paper's γ/τ", ("wb",),
                        (0, 1, 2), ("train.loss.value.gamma=0.93",))  # fmt: skip

    def expected(column, approach, seed, variant=None):  # the variant asks another γ
        return {"train": {"gamma": 0.93 if variant else 0.98}, "seed": seed}

    def config(seed, gamma):
        return {"train": {"gamma": gamma}, "seed": seed}

    for seed in (0, 1):  # rewrite the runs at the settings asked
        fake_run(outputs, "wb", "VF_quasi", seed, [0.5, 0.7][seed], 0.5, variant="paper_iqe",
                 config=config(seed, 0.93))  # fmt: skip
    fake_run(outputs, "wb", "VF_quasi", 0, 0.9, 0.8, config=config(0, 0.98))
    fake_run(outputs, "wb-random", "VF_quasi", 0, 0.4, 0.6, config=config(0, 0.98))
    md, png, table = write_table(
        outputs, results, ["wb"], ["VF", "VF_quasi"], [0], "cpu", expected=expected,
        extra_columns={"wb-random": ["VF_quasi"]}, variants=[paper_iqe],
    )  # fmt: skip
    text = md.read_text()
    rows = table_rows(text)
    assert "| Approach | WB | WB (random layouts) |" in text and "2/3 runs finished" in text
    assert "per column: WB 1/2 (seed 0: 1 of 2, VF_quasi) · WB (random layouts) 1/1." in text
    assert rows["VF"] == "| VF | not run · paper 0.94 | – |"  # not asked in the extra column
    assert rows["VF_quasi"].endswith("| 0.400 ± n/a [0.33, 0.47] (1 seed) · Spearman 0.60 |")
    assert table.cells["VF_quasi", "wb"].success == [0.9]  # the variant's runs are not cells
    variant_row = next(line for line in text.splitlines() if line.startswith("| VF_quasi at"))
    assert variant_row == (
        "| VF_quasi at the paper's γ/τ (paper_iqe: `train.loss.value.gamma=0.93`)"
        " | 0.600 ± 0.141 [0.55, 0.65] (2/3 seeds) · paper 0.96 · Spearman 0.50"
        " · table's VF_quasi 0.900 |"
    )
    assert "## Variants (labelled extra rows, not cells)" in text
    assert "- paper_iqe / wb seed 2: train.loss.value.gamma: 0.98 -> 0.93" in text
    assert "WB (random layouts) (trained on a random layout per trajectory" in text
    assert png.read_bytes()[:8] == PNG


def test_a_variant_row_shows_its_own_paper_number_and_the_cells_beside_it(tmp_path):
    from torchrl_jepa.experiment.table import Variant

    outputs, results = tmp_path / "outputs", tmp_path / "results"
    for approach, rate in (("pred_VCReg", 0.5), ("VF", 0.9)):
        fake_run(outputs, "ws", approach, 0, rate, 0.7)
    fake_run(outputs, "ws", "two_level", 0, 0.88, 0.8, variant="two_level")
    two_level = Variant("two_level", "two_level", "two levels", ("ws",), (0,), paper=0.6,
                        beside=("pred_VCReg", "VF"))  # fmt: skip
    md, _, _ = write_table(outputs, results, ["ws"], ["pred_VCReg", "VF"], [0], "cpu",
                           variants=[two_level])  # fmt: skip
    row = next(line for line in md.read_text().splitlines() if line.startswith("| two levels"))
    assert row == (
        "| two levels (two_level: the table's settings) | 0.880 ± n/a [0.83, 0.92] (1 seed)"
        " · paper 0.60 · Spearman 0.80 · table's pred_VCReg 0.500 · table's VF 0.900 |"
    )
    with pytest.raises(ValueError, match="beside names"):
        Variant("x", "VF", "x", ("ws",), (0,), beside=("nope",))
    with pytest.raises(ValueError, match="paper must be a success rate"):
        Variant("x", "VF", "x", ("ws",), (0,), paper=60.0)
    with pytest.raises(ValueError, match="takes 'label', 'columns', 'seeds', 'overrides', 'paper'"):
        rt.variants_asked({"x": {"approach": "VF", "papers": 0.5}}, ["wb"], ["VF"])


def test_the_default_table_asks_for_the_random_layout_column_and_the_variants(tmp_path):
    outputs, results, data = tmp_path / "outputs", tmp_path / "results", tmp_path / "data"
    extra = ["eval.curve_steps=[]", "eval.plots=false"]
    table_cfg = _compose_table()
    variants = rt.variants_asked(
        OmegaConf.to_container(table_cfg.variants), ["wb"], list(APPROACH_ORDER)
    )
    paper_iqe = next(v for v in variants if v.name == "paper_iqe")
    with initialize_config_dir(config_dir=CONFIG_DIR, version_base="1.3"):  # what the table asks
        config = stored_config(
            rt.recipe_config("wb", "VF_quasi", "smoke", ["seed=1", *extra], paper_iqe)
        )
    assert (
        config["train"]["loss"]["value"]["gamma"],
        config["train"]["loss"]["value"]["expectile"],
    ) == (0.93, 0.6)
    fake_run(outputs, "wb", "VF_quasi", 1, 0.75, 0.5, "smoke", config, variant="paper_iqe")
    common = [SCRIPT, "tasks=[wb]", "approaches=[pred_VCReg,VF_quasi]", "scale=smoke",
              "logger=none", f"outputs={outputs}", f"results={results}",
              'extra=["eval.plots=false",' + f'"data.root={data}"]']  # fmt: skip
    out = _run([*common, "dry_run=true"])
    assert out.returncode == 0, out.stderr
    text = out.stdout
    # 6 cells, the random-layout column's 6 runs, paper_iqe's 3 (1 finished), joint's 1
    assert "16 jobs, 1 finished, 15 to run" in text
    assert "to run: task=wb-random approach=VF_quasi seed=2" in text
    assert "to run: task=wb approach=pred_VCReg seed=0 variant=joint" in text
    assert "to run: task=wb approach=VF_quasi seed=1 variant=paper_iqe" not in text
    assert f"dataset wb-random: {data}/wb-random-n16-len64-seed0 (missing" in text
    commands = [line.strip() for line in text.splitlines() if "offline_vf_jepa.py -m" in line]
    assert len(commands) == 4
    assert "approach=pred_VCReg,VF_quasi seed=0,1,2" in commands[1]
    assert commands[1].endswith("task.layout=random 'eval.curve_steps=[]' eval.plots=false"
                                f" data.root={data}")  # fmt: skip
    assert "${scale_name}-paper_iqe-seed${seed}" in commands[2]
    assert "train.loss.value.gamma=0.93 train.loss.value.expectile=0.6" in commands[2]
    assert "approach=pred_VCReg seed=0 " in commands[3] and "train.steps=3000" in commands[3]
    # the ladders asked (VF is not among the approaches), after the runs
    assert "ladder 1/2 (task=wb approach=VF_quasi seed=0):" in text
    assert f"diagnose_planning.py {outputs}/wb-fixed/VF_quasi/smoke-seed0" in text
    assert "ladder 2/2 (task=wb approach=pred_VCReg seed=0):" in text

    out = _run([*common, "render_only=true"])
    assert out.returncode == 0, out.stderr
    table = (results / "table2.md").read_text()
    assert "| Approach | WB | WB (random layouts) |" in table
    assert "| VF_quasi at the paper's IQE γ 0.93, τ 0.6 (paper_iqe:" in table
    assert "0.750 ± n/a [0.69, 0.80] (1/3 seeds)" in table  # its run is at the variant's settings
    assert "Runs left out" not in table


def test_bad_options_exit_2_with_the_problem_named(tmp_path):
    out = _run([SCRIPT, "tasks=[wb-spiral]", "dry_run=true", f"outputs={tmp_path}"],
               full_error=False)  # fmt: skip
    assert out.returncode == 2
    assert "error: unknown table column 'wb-spiral'" in out.stderr
    assert "Traceback" not in out.stderr
    assert not any(tmp_path.iterdir())  # refused before anything is written
    # the other checks raise the same ConfigError (what the script turns into exit 2), in-process
    variant = "+variants.v={approach: VF, overrides: ['seed=3']}"
    for bad, problem in (
        (variant, "variants.v.overrides='seed=3' sets 'seed'"),
        ("ladders.wb=[VF_spiral]", "approaches of ladders.wb"),
    ):
        with pytest.raises(ConfigError, match=re.escape(problem)):
            rt.plan_of(_compose_table(bad))
    # every column has oracles (Wall and Maze): a Maze ladder is asked like a Wall one
    plan = rt.plan_of(_compose_table("+ladders.maze=[VF,pred_VCReg]"))
    assert (
        rt.Job("maze", "VF", 0) in plan.ladders and rt.Job("maze", "pred_VCReg", 0) in plan.ladders
    )
    (tmp_path / "README.md").write_text("# no table block here\n")
    for readme, problem in (
        (tmp_path / "README.md", "has no <!-- table2:begin --> ... <!-- table2:end --> block"),
        (tmp_path / "missing.md", "No such file or directory"),
    ):
        with pytest.raises(ConfigError, match=re.escape(f"readme={readme}: ")) as err:
            rt.readme_of(str(readme))
        assert problem in str(err.value)
    # ... and the script checks the README before it renders anything
    readme = tmp_path / "README.md"
    out = _run([SCRIPT, f"readme={readme}", "render_only=true", f"outputs={tmp_path}",
                f"results={tmp_path}"], full_error=False)  # fmt: skip
    assert out.returncode == 2 and f"error: readme={readme}: " in out.stderr, out.stderr
    assert "has no <!-- table2:begin -->" in out.stderr
    assert not (tmp_path / "table2.md").exists()


def test_the_short_table_goes_between_the_readme_markers(tmp_path):
    from torchrl_jepa.experiment.table import replace_summary, write_table

    outputs = tmp_path / "outputs"
    fake_run(outputs, "wb", "VF", 0, 0.9, 0.9)
    fake_run(outputs, "wb", "VF", 1, 0.7, 0.9)
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- table2:begin -->\nold\n<!-- table2:end -->\nrest\n")
    write_table(outputs, tmp_path / "results", ["wb"], ["VF", "VF_quasi"], [0, 1], "cpu",
                readme=readme)  # fmt: skip
    text = readme.read_text()
    assert text.startswith("intro\n<!-- table2:begin -->\n| Approach | WB |\n")
    assert text.endswith("\n<!-- table2:end -->\nrest\n") and "old" not in text
    assert "| VF | **0.80** ± 0.14 (2 seeds) · paper 0.94 |" in text
    assert "| VF_quasi | not run · paper 0.96 |" in text
    assert "2 of 4 runs (seeds [0, 1]) finished" in text
    assert "Runs finished per column: WB 2/4 (seed 0: 1 of 2, VF; seed 1: 1 of 2, VF)." in text
    assert "[results/table2.md](results/table2.md)" in text
    with pytest.raises(ValueError, match="no <!-- table2:begin --> ... <!-- table2:end --> block"):
        replace_summary("no block", "x")


def test_the_readme_shows_the_committed_runs(tmp_path):
    """README.md's short table is what the committed runs render to (re-render it with
    ``python recipes/reproduce_table.py render_only=true outputs=results/runs readme=README.md``)."""
    readme = tmp_path / "README.md"
    readme.write_bytes((ROOT / "README.md").read_bytes())
    out = _run([SCRIPT, "render_only=true", f"outputs={ROOT / 'results' / 'runs'}",
                f"results={tmp_path / 'results'}", f"readme={readme}"])  # fmt: skip
    assert out.returncode == 0, out.stderr
    block = readme.read_text().split("<!-- table2:begin -->")[1].split("<!-- table2:end -->")[0]
    committed = (ROOT / "README.md").read_text()
    assert block in committed, "README.md's Table 2 is stale: re-render it (see the docstring)"


@pytest.mark.parametrize(
    ("launcher", "expected"),
    [
        (
            ["launcher=joblib", "jobs=2"],
            [
                "hydra_joblib_launcher.joblib_launcher.JoblibLauncher",
                "n_jobs: 2",
                "batch_size: '1'",
            ],
        ),
        (
            ["launcher=submitit_slurm", "launcher.params.partition=cpu"],
            [
                "hydra_submitit_launcher.submitit_launcher.SlurmLauncher",
                "partition: cpu",
                "timeout_min: 480",
                "cpus_per_task: 4",
                "max_num_timeout: 3",
            ],
        ),
        (
            ["launcher=submitit_slurm_gpu", "launcher.params.partition=gpu"],
            [
                "hydra_submitit_launcher.submitit_launcher.SlurmLauncher",
                "partition: gpu",
                "gpus_per_node: 1",
                "cpus_per_task: 8",
                "max_num_timeout: 3",
            ],
        ),
    ],
)
def test_launcher_commands_compose(launcher, expected, tmp_path):
    """The recipe command a launcher choice builds composes (--cfg hydra; no -m with --cfg)."""
    cfg = _compose_table(*launcher)
    command = rt.build_command(
        rt.Group(("wb",), ("VF",), (0,)),
        scale="smoke",
        outputs=tmp_path / "outputs",
        threads=1,
        logger="none",
        launcher=rt.launcher_overrides(OmegaConf.to_container(cfg.launcher, resolve=True)),
        extra=[f"data.root={tmp_path / 'data'}"],
        sweep_dir=tmp_path / "outputs" / "multirun" / "x",
    )
    assert command[2] == "-m"
    out = _run([*command[1:2], *command[3:], "--cfg", "hydra"])
    assert out.returncode == 0, out.stderr
    for line in expected:
        assert line in out.stdout, line
    assert f"dir: {tmp_path / 'outputs' / 'multirun' / 'x'}" in out.stdout
    assert "subdir: ${task.name}/${approach.name}/seed${seed}" in out.stdout
    assert not (tmp_path / "outputs").exists()


def test_render_only_with_a_mistyped_outputs_keeps_the_table(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    (results / "table2.md").write_text("the committed table")
    readme = tmp_path / "README.md"
    readme.write_text("intro\n<!-- table2:begin -->\nold\n<!-- table2:end -->\n")
    out = _run([SCRIPT, "tasks=[wb]", "approaches=[VF]", "seeds=1", "extra_columns=null",
                "variants=null", "render_only=true", f"outputs={tmp_path / 'outptus'}",
                f"results={results}", f"readme={readme}"], full_error=False)  # fmt: skip
    assert out.returncode == 2 and "holds none of the 1 finished runs" in out.stderr, out.stderr
    assert (results / "table2.md").read_text() == "the committed table"
    assert "old" in readme.read_text()
