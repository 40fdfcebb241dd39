"""A smoke run's numbers, pinned: refactors of the recipe and the library must not change them.

A smoke run is chaotic: one rounding difference early in training moves its MPC outcome by
several px. fp32 alone does not make it reproducible across the CPUs this project runs on (Intel
AMX, AMD AVX-512, AMD AVX2-only): the vectorized kernels that torch, MKL and oneDNN pick per CPU
round differently (the first pins, which held on an AVX2-only AMD CPU, missed the final
distance by 15 % on an AMX Intel one). So the run is made in a subprocess with the
CPU-independent code paths only: ATen's scalar kernels (``ATEN_CPU_CAPABILITY=default``), MKL's
conditional numerical reproducibility (``MKL_CBWR=COMPATIBLE``), no oneDNN and no NNPACK
(``torch.backends``) and one thread. Re-pinned so at commit "Maze learned-distance table: the
affinity check's tolerance follows ..." on an AMX CPU, where the numbers came out bit-identical
under every ISA cap of MKL and oneDNN tried (SSE4.2, AVX2, AVX-512/AMX). A deliberate change of
behaviour updates them in its own commit and says why.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

PINNED = {
    # approach: (success, mean final distance, value-quality Spearman, final train loss, probe R²)
    "VF_quasi": (0.0, 30.795494079589844, -0.18388278388278384, 5.4310150146484375, 0.33381995),
    "pred_VCReg": (0.0, 36.555110931396484, -0.31140109890109885, 11.445390701293945, 0.36093168),
}

CPU_INDEPENDENT = {
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

SMOKE_RUN = """
import sys
import torch

torch.backends.mkldnn.enabled = False
torch.backends.nnpack.set_flags(False)
root, approach, tmp = sys.argv[1:4]
sys.path.insert(0, root + "/recipes")
from hydra import compose, initialize_config_dir

import offline_vf_jepa

overrides = [
    "scale=smoke", "logger=none", f"approach={approach}", f"run_dir={tmp}/run",
    f"data.root={tmp}/data", "train.bf16=false", "planner.bf16=false", "train.threads=1",
    "eval.plots=false",
]
with initialize_config_dir(config_dir=root + "/recipes/config", version_base="1.3"):
    offline_vf_jepa.train_and_evaluate(compose(config_name="offline_vf_jepa", overrides=overrides))
"""


@pytest.mark.parametrize("approach", sorted(PINNED))
def test_smoke_run_numbers_are_pinned(approach, tmp_path):
    env = {**os.environ, **CPU_INDEPENDENT}
    done = subprocess.run(
        [sys.executable, "-c", SMOKE_RUN, str(ROOT), approach, str(tmp_path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stderr[-3000:]
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    success, final, spearman, loss, probe = PINNED[approach]
    assert m["mpc"]["success_rate"] == success
    assert m["mpc"]["mean_final_distance"] == pytest.approx(final, rel=1e-3)
    assert m["value_quality"]["spearman"] == pytest.approx(spearman, abs=2e-3)
    assert m["final_train"]["loss"] == pytest.approx(loss, rel=1e-3)
    assert m["latent_probe"]["position_r2"] == pytest.approx(probe, abs=2e-3)
