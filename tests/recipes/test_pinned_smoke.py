"""A smoke run's numbers, pinned: refactors of the recipe and the library must not change them.

Pinned at commit "Table driver: run dirs and the budget table carry the layout mode" (after the
layout modes, before the recipe was split into package helpers), fp32 so that CPUs with and
without bf16 units agree. A deliberate change of behaviour updates these numbers in its own
commit and says why.
"""

import json
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

PINNED = {
    # approach: (success, mean final distance, value-quality Spearman, final train loss, probe R²)
    "VF_quasi": (0.0, 36.10821533203125, -0.19546703296703294, 5.402115821838379, 0.33941396),
    "pred_VCReg": (0.0, 36.55511474609375, -0.31140109890109885, 11.445305824279785, 0.36092834),
}


@pytest.mark.parametrize("approach", sorted(PINNED))
def test_smoke_run_numbers_are_pinned(approach, tmp_path):
    import offline_vf_jepa

    overrides = [
        "scale=smoke",
        "logger=none",
        f"approach={approach}",
        f"run_dir={tmp_path / 'run'}",
        f"data.root={tmp_path / 'data'}",
        "train.bf16=false",
        "planner.bf16=false",
        "train.threads=1",
        "eval.plots=false",
    ]
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        offline_vf_jepa.train_and_evaluate(
            compose(config_name="offline_vf_jepa", overrides=overrides)
        )
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    success, final, spearman, loss, probe = PINNED[approach]
    assert m["mpc"]["success_rate"] == success
    assert m["mpc"]["mean_final_distance"] == pytest.approx(final, rel=1e-3)
    assert m["value_quality"]["spearman"] == pytest.approx(spearman, abs=2e-3)
    assert m["final_train"]["loss"] == pytest.approx(loss, rel=1e-3)
    assert m["latent_probe"]["position_r2"] == pytest.approx(probe, abs=2e-3)
