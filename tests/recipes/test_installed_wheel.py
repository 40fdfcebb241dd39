"""A run's tools work from an installed wheel: ``load_run_config`` rebuilds a finished run from its
own ``config.full.json``, with no checkout (no ``recipes/config``) in reach."""

import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The package built as a wheel and installed into a folder of its own (no dependencies:
    they come from this environment)."""
    tmp = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
         "-w", str(tmp / "dist"), str(ROOT)],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    if build.returncode:
        pytest.skip(f"cannot build a wheel here: {build.stderr[-500:]}")
    (wheel,) = (tmp / "dist").glob("torchrl_jepa-*.whl")
    subprocess.run(
        [sys.executable, "-m", "pip", "install", "--no-deps", "-q", "--target",
         str(tmp / "site"), str(wheel)],
        check=True, capture_output=True, timeout=300,
    )  # fmt: skip
    return tmp / "site"


def test_load_run_config_from_an_installed_wheel(installed, tmp_path):
    import offline_vf_jepa

    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    run_dir = tmp_path / "run"
    overrides = ["scale=smoke", "logger=none", "train.threads=1", "train.steps=3",
                 f"run_dir={run_dir}", f"data.root={tmp_path / 'data'}"]  # fmt: skip
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        offline_vf_jepa.train_and_evaluate(compose("offline_vf_jepa", overrides=overrides))
    probe = (
        "import torchrl_jepa; from torchrl_jepa.experiment.run import load_run_config;"
        f" run = load_run_config({str(run_dir)!r});"
        " print(torchrl_jepa.__file__, run.train.steps, run.model.encoder, run.data.root)"
    )
    outside = tmp_path / "elsewhere"
    outside.mkdir()
    result = subprocess.run(
        [sys.executable, "-c", probe], cwd=outside, capture_output=True, text=True, timeout=120,
        env={"PYTHONPATH": str(installed), "PATH": "/usr/bin:/bin"},
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    where, steps, encoder, root = result.stdout.split()
    assert Path(where).is_relative_to(installed), "the wheel's package, not the checkout's"
    assert (steps, encoder, root) == ("3", "tiny", str(tmp_path / "data"))
