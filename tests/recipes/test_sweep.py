"""The tau/gamma sweep: its configs expand to the appendix's jobs, a real multirun, the figure."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "recipes"))

import sweep_tau_gamma  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def test_sweep_configs_expand_to_the_appendix_jobs():
    gamma = sweep_tau_gamma.sweep_jobs("gamma", seeds=2)
    assert len(gamma) == 2 * 8 * 2  # approaches x gammas x seeds
    assert ["+sweep=gamma", "approach=VF_quasi", "train.loss.value.gamma=0.93", "seed=1"] in gamma
    tau = sweep_tau_gamma.sweep_jobs("tau_vf_quasi")
    assert [j[1] for j in tau] == [
        f"train.loss.value.expectile={t}" for t in (0.5, 0.6, 0.7, 0.8, 0.9, 0.95)
    ]
    # the fixed settings of each sweep: WS data of another seed, tau 0.7 / the paper's gamma
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        g = compose("offline_vf_jepa", overrides=["+sweep=gamma"])
        t = compose("offline_vf_jepa", overrides=["+sweep=tau_vf_quasi"])
    assert g.task.name == "ws" and g.data.seed == 7 and g.train.loss.value.expectile == 0.7
    assert t.approach.name == "VF_quasi" and t.train.loss.value.gamma == 0.93 and t.data.seed == 7


def test_dry_run_prints_the_multirun_and_launches_nothing(tmp_path, capsys):
    sweep_tau_gamma.main(
        ["--dry-run", "--sweeps", "tau_vf", "--launcher", "joblib", "--outputs", str(tmp_path)]
    )
    out = capsys.readouterr().out
    assert "tau_vf: 6 jobs" in out and "-m +sweep=tau_vf" in out and "hydra/launcher=joblib" in out
    assert not any(tmp_path.iterdir())


def test_a_real_sweep_multirun_and_its_figure(tmp_path):
    """Two tau values of the VF sweep at smoke scale through hydra -m, then the figure."""
    outputs = tmp_path / "outputs"
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "offline_vf_jepa.py"),
        "-m",
        "+sweep=tau_vf",
        "train.loss.value.expectile=0.6,0.9",
        "scale=smoke",
        "logger=none",
        "eval.plots=false",
        "train.threads=1",
        f"data.root={tmp_path / 'data'}",
        f"run_dir={outputs}/tau/${{approach.name}}/tau${{train.loss.value.expectile}}",
        f"hydra.sweep.dir={tmp_path / 'multirun'}",
    ]
    subprocess.run(cmd, check=True, capture_output=True, timeout=600)
    records = sweep_tau_gamma.collect(outputs, "smoke")
    assert sorted(r["tau"] for r in records) == [0.6, 0.9]
    assert sweep_tau_gamma.collect(outputs, "table") == []  # a figure never mixes budgets
    assert {r["approach"] for r in records} == {"VF"} and {r["gamma"] for r in records} == {0.98}
    figure = sweep_tau_gamma.plot(records, tmp_path / "fig.png")
    assert figure.read_bytes()[:8] == PNG
    assert all(-1 <= r["spearman"] <= 1 for r in records)
    table = sweep_tau_gamma.write_markdown(records, tmp_path / "fig.md").read_text()
    for r in records:
        assert f"| VF | {r['tau']:g} | 1 | {r['success']:.2f} | {r['spearman']:.3f} |" in table
    assert "| VF | 0.98 |" not in table  # neither run lies on the gamma curve (tau = 0.7)


def test_runs_are_shared_between_the_curves_they_lie_on():
    """One run directory per (approach, gamma, tau): the point at tau 0.7 and the paper's gamma
    is trained once and drawn on both curves."""
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        dirs = {
            name: compose(
                "offline_vf_jepa",
                overrides=[f"+sweep={name}", "train.loss.value.gamma=0.98", *extra],
            ).run_dir
            for name, extra in (
                ("gamma", ["approach=VF", "train.loss.value.expectile=0.7"]),
                ("tau_vf", ["train.loss.value.expectile=0.7"]),
            )
        }
    assert dirs["gamma"] == dirs["tau_vf"]
    rec = {"approach": "VF", "gamma": 0.98, "tau": 0.7}
    assert sweep_tau_gamma.on_curve(rec, "gamma") and sweep_tau_gamma.on_curve(rec, "tau")
    assert not sweep_tau_gamma.on_curve({**rec, "tau": 0.9}, "gamma")
    assert not sweep_tau_gamma.on_curve({**rec, "gamma": 0.9}, "tau")
    quasi = {"approach": "VF_quasi", "gamma": 0.93, "tau": 0.6}
    assert sweep_tau_gamma.on_curve(quasi, "tau") and not sweep_tau_gamma.on_curve(quasi, "gamma")


def test_the_tau_curve_follows_the_gamma_curve_s_best_gamma():
    """The appendix's procedure: gamma first (tau 0.7), then tau at the chosen gamma; the
    selection is the best point of each (ties in success broken by Spearman)."""
    import argparse

    import sweep_tau_gamma as s

    def run(approach, gamma, tau, success, rho):
        return {"approach": approach, "gamma": gamma, "tau": tau, "seed": 0, "success": success,
                "spearman": rho, "episodes": 50, "scale": "table"}  # fmt: skip

    records = [
        run("VF", 0.98, 0.7, 0.70, 0.6), run("VF", 0.99, 0.7, 0.84, 0.8),
        run("VF", 0.99, 0.8, 0.90, 0.8), run("VF", 0.98, 0.8, 0.95, 0.9),  # off the tau curve
        run("VF_quasi", 0.95, 0.7, 0.58, 0.5), run("VF_quasi", 0.98, 0.7, 0.58, 0.7),
    ]  # fmt: skip
    assert s.chosen_gammas(records) == {"VF": 0.99, "VF_quasi": 0.98}
    assert s.selection(records) == {
        "VF": {"gamma": 0.99, "expectile": 0.8},
        "VF_quasi": {"gamma": 0.98, "expectile": 0.7},
    }
    taus = s.curve_points(records, "tau", "success", s.chosen_gammas(records))
    assert sorted(taus["VF"]) == [0.7, 0.8]
    args = argparse.Namespace(scale="table", seeds=1, launcher="basic", jobs=1, extra=[])
    assert "train.loss.value.gamma=0.99" in s.multirun_command(
        "tau_vf", args, s.chosen_gammas(records)
    )
    assert not any(
        o.startswith("train.loss.value.gamma") for o in s.multirun_command("tau_vf", args, {})
    )


def test_the_best_point_is_checked_against_the_runner_up():
    """Two-proportion z with episodes pooled over seeds: 42/50 vs 35/50 is within noise
    (z = 1.66, by hand: p = 0.77, se = sqrt(0.77 * 0.23 * 2 / 50) = 0.0842, 0.14 / 0.0842);
    the same rates over 3 seeds each are resolved (z = 2.881)."""
    import sweep_tau_gamma as s

    def run(gamma, success, seed=0):
        return {"approach": "VF", "gamma": gamma, "tau": 0.7, "seed": seed, "success": success,
                "spearman": 0.5, "episodes": 50, "scale": "table"}  # fmt: skip

    one = [run(0.98, 0.70), run(0.99, 0.84), run(0.95, 0.20)]
    best, second, z = s.runner_up_gap(s.curve_points(one, "gamma", "success")["VF"])
    assert (best, second) == (0.99, 0.98) and abs(z - 1.663) < 1e-3
    three = [run(g, p, seed) for seed in range(3) for g, p in ((0.98, 0.70), (0.99, 0.84))]
    _, _, z3 = s.runner_up_gap(s.curve_points(three, "gamma", "success")["VF"])
    assert abs(z3 - 2.881) < 1e-3
    lines = s.noise_lines(one)
    assert "- VF, gamma: best 0.99 vs runner-up 0.98, z = 1.66 (1 and 1 seed(s)): within noise" in (
        "\n".join(lines)
    )
    assert "resolved" in "\n".join(s.noise_lines(three))
    assert s.runner_up_gap({0.9: [run(0.9, 0.5)]}) is None
