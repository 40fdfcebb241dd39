"""recipes/report_generalization.py: the ablation table and figure from run directories."""

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import report_generalization as rg  # noqa: E402


def _fake(runs: Path, split: str, approach: str, name: str, rate: float, ladder=None,
          report="ladder", config=None, trajectories=None) -> None:  # fmt: skip
    run = runs / split / approach / name
    run.mkdir(parents=True)
    mpc = {"success_rate": rate, "success_ci95_low": rate - 0.1, "success_ci95_high": rate + 0.1,
           "episodes": 50}  # fmt: skip
    metrics = {"mpc": mpc, "seconds": {"train": 600, "eval": 120},
               "value_quality": {"spearman": 0.5}, "latent_probe": {"position_r2": 0.8}}  # fmt: skip
    if config is not None:
        metrics["config"] = config
        metrics["budget"] = {"distinct_trajectories": trajectories}
    (run / "metrics.json").write_text(json.dumps(metrics))
    if ladder:
        rows = [{"row": f"{k} x", "success": v, "episodes": 50} for k, v in ladder.items()]
        (run / "diagnosis").mkdir()
        (run / "diagnosis" / f"{report}.json").write_text(json.dumps({"rows": rows}))


def test_the_table_lists_every_finished_run_with_its_ladder(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    out.mkdir()
    (out / "generalization.md").write_text(f"intro\n{rg.BEGIN}\nold\n{rg.END}\nafter\n")
    _fake(runs, "wb-val", "VF", "base-seed0", 0.42,
          {"(a)": 1.0, "(b)": 1.0, "(c)": 0.78, "(d)": 0.44})  # fmt: skip
    _fake(runs, "wb-val", "VF", "spatial8-seed0", 0.6)
    measured = runs / "wb-val" / "VF" / "spatial8-seed0" / "diagnosis"  # measure_prediction.py's
    measured.mkdir()
    split = lambda r: {"relative_error": r}  # noqa: E731
    (measured / rg.PREDICTION_REPORT).write_text(
        json.dumps({"eval": split(0.48), "train": split(0.5)})
    )
    kind = lambda r: {"count": 9, "error": 1.0, "displacement": 1.0, "relative": r}  # noqa: E731
    one_step = {"error": 1.0, "free": kind(0.47), "wall": kind(0.63), "door": kind(None)}
    (measured / rg.KINDS_REPORT).write_text(json.dumps({"eval": {"one_step": one_step}}))
    (runs / "wb-val" / "VF" / "broken-seed0").mkdir()
    (runs / "wb-val" / "VF" / "broken-seed0" / "metrics.json").write_text("{")
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    assert text.startswith("intro\n") and text.endswith("after\n") and "old" not in text
    assert (
        "| wb-val | VF | base | 0 | **0.42** [0.32, 0.52] | 0.78 / 0.44 (50) | – | – | 0.50 | 0.80"
        " | 12 |" in text
    )
    assert (
        "| wb-val | VF | spatial8 | 0 | **0.60** [0.50, 0.70] | – | 0.48 / 0.50 | 0.63 / 0.47"
        " | 0.50 |" in text
    )
    assert "broken" not in text and (out / "generalization.png").stat().st_size > 1000


def test_a_run_from_another_s_encoder_shows_the_source_s_row_c(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    _fake(runs, "wb-val", "VF", "src-seed0", 0.5, {"(a)": 1, "(b)": 1, "(c)": 0.82, "(d)": 0.5})
    _fake(runs, "wb-val", "VF", "wide-seed0", 0.68)
    metrics = runs / "wb-val" / "VF" / "wide-seed0" / "metrics.json"
    m = json.loads(metrics.read_text())
    m["budget"] = {"encoder_from": "outputs/gen/wb-val/VF/src-seed0"}  # where it ran
    metrics.write_text(json.dumps(m))
    _fake(runs, "wb-val", "VF", "orphan-seed0", 0.3)  # a source that is not in the table
    orphan = runs / "wb-val" / "VF" / "orphan-seed0" / "metrics.json"
    m = json.loads(orphan.read_text())
    m["budget"] = {"encoder_from": "elsewhere/wb-val/VF/gone-seed0"}
    orphan.write_text(json.dumps(m))
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    assert "| wb-val | VF | wide | 0 | **0.68** [0.58, 0.78] | 0.82 (the source's) / – |" in text
    assert "| wb-val | VF | orphan | 0 | **0.30** [0.20, 0.40] | – |" in text


def test_a_row_c_only_ladder_shows_row_c_beside_the_run_s_evaluation(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    _fake(runs, "wb-val", "VF", "long-seed0", 0.3, {"(c)": 0.78}, report=rg.ROW_C_REPORT)
    _fake(runs, "wb-val", "VF", "few-seed0", 0.4, {"(c)": 0.7}, report=rg.ROW_C_REPORT)
    few = runs / "wb-val" / "VF" / "few-seed0" / "diagnosis" / f"{rg.ROW_C_REPORT}.json"
    few.write_text(few.read_text().replace('"episodes": 50', '"episodes": 25'))
    _fake(runs, "wb-val", "VF", "other-seed0", 0.5, {"(c)": 0.9}, report="horizon")
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    assert "| wb-val | VF | long | 0 | **0.30** [0.20, 0.40] | 0.78 / 0.30 (50) |" in text
    # other problems than the evaluation's: no row (d) to pair with it
    assert "| wb-val | VF | few | 0 | **0.40** [0.30, 0.50] | 0.70 / – (25) |" in text
    assert "| wb-val | VF | other | 0 | **0.50** [0.40, 0.60] | – |" in text


def test_variants_of_several_seeds_are_pooled(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    _fake(runs, "wb-val", "VF", "stream-seed0", 0.56, {"(a)": 1, "(b)": 1, "(c)": 0.8, "(d)": 0.56})
    _fake(runs, "wb-val", "VF", "stream-seed1", 0.34, {"(a)": 1, "(b)": 1, "(c)": 0.7, "(d)": 0.3})
    _fake(runs, "wb-val", "VF", "base-seed0", 0.42)
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    assert (
        "| wb-val | VF | stream | 2 | **0.45** [0.36, 0.55] | 0.56, 0.34 | 0.75 / 0.43 (2 seeds) |"
        in text
    )
    assert "| wb-val | VF | base | 1 |" not in text  # one seed: the main table only


def test_row_c_only_ladders_pool_with_the_runs_evaluations_as_row_d(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    for seed, (rate, c) in enumerate([(0.52, 0.82), (0.48, 0.80), (0.56, 0.72)]):
        _fake(runs, "wb-random", "VF", f"held-seed{seed}", rate, {"(c)": c}, report=rg.ROW_C_REPORT)
    _fake(runs, "wb-random", "VF_quasi", "held-seed0", 0.4, {"(c)": 0.7}, report=rg.ROW_C_REPORT)
    _fake(runs, "wb-random", "VF_quasi", "held-seed1", 0.3)  # no ladder yet
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    assert (
        "| wb-random | VF | held | 3 | **0.52** [0.44, 0.60] | 0.52, 0.48, 0.56 | 0.78 / 0.52 (3 seeds) |"
        in text
    )
    assert "| 0.40, 0.30 | 0.70 / 0.40 (1 seed) |" in text


def _config(seed=0, train_layouts=0, source="disk", lr=1e-3):
    return {"seed": seed, "task": {"name": "wb", "layout": "validation", "train_layouts": train_layouts},
            "data": {"seed": 0, "num_trajectories": 1000, "source": source},
            "train": {"lr": lr}}  # fmt: skip


def test_runs_that_differ_only_in_their_data_make_a_data_curve(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    _fake(runs, "wb-val", "VF", "gen-seed0", 0.4, config=_config(), trajectories=1000)
    _fake(runs, "wb-val", "VF", "gen-seed1", 0.3, config=_config(seed=1), trajectories=1000)
    _fake(runs, "wb-val", "VF", "gen-tl100-seed0", 0.6, {"(c)": 0.9}, report=rg.ROW_C_REPORT,
          config=_config(train_layouts=100), trajectories=1000)  # fmt: skip
    _fake(runs, "wb-val", "VF", "stream-seed0", 0.5, config=_config(source="stream"),
          trajectories=7500)  # fmt: skip
    # another setting than the data's: not a point of that curve, and alone: no curve
    _fake(runs, "wb-val", "VF", "lr-seed0", 0.9, config=_config(lr=3e-4), trajectories=1000)
    _fake(runs, "wb-val", "VF_quasi", "gen-seed0", 0.2, config=_config(), trajectories=1000)
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    curve = text[text.index("Data curves") :]
    assert (
        "| wb-val | VF | gen-tl100 | 100 | 1000 | 10.0 | 1 | **0.60** [0.46, 0.72] | 0.90 / 0.60 |"
        in curve
    )
    assert "| wb-val | VF | gen | 718 | 1000 | 1.4 | 2 | **0.35** [0.26, 0.45] | – |" in curve
    assert "| wb-val | VF | stream | 718 | 7500 | 10.4 | 1 | **0.50** [0.37, 0.63] | – |" in curve
    assert "lr" not in curve and "VF_quasi" not in curve
    # rows in the order of the layouts, then the trajectories
    assert curve.index("gen-tl100") < curve.index("| gen |") < curve.index("stream")


def test_a_maze_data_curve_counts_the_mazes_of_its_split(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    for n, rate in ((1000, 0.4), (3000, 0.5)):
        config = {"seed": 0, "task": {"name": "maze", "split": "validation"},
                  "data": {"seed": 0, "num_trajectories": n, "source": "disk"}}  # fmt: skip
        _fake(runs, "maze-val", "VF", f"n{n}-seed0", rate, config=config, trajectories=n)
    rg.main(["--runs", str(runs), "--out", str(out)])
    text = (out / "generalization.md").read_text()
    assert "| maze-val | VF | n1000 | 4 | 1000 | 250.0 | 1 |" in text  # 4 training mazes
    assert "| maze-val | VF | n3000 | 4 | 3000 | 750.0 | 1 |" in text


def test_no_finished_run_is_an_error(tmp_path):
    with pytest.raises(SystemExit, match="no finished run"):
        rg.main(["--runs", str(tmp_path), "--out", str(tmp_path)])
