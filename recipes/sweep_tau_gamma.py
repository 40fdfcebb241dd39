"""The appendix's tau/gamma sweep for VF and VF_quasi, through hydra multiruns, and its figure.

    python recipes/sweep_tau_gamma.py                          # scale=table, 1 seed, basic launcher
    python recipes/sweep_tau_gamma.py --seeds 3 --launcher joblib --jobs 2
    python recipes/sweep_tau_gamma.py --dry-run                # print the jobs, run nothing
    python recipes/sweep_tau_gamma.py --plot-only              # redraw from finished runs

The sweeps are hydra configs (``recipes/config/sweep/{gamma,tau_vf,tau_vf_quasi}.yaml``): WS data
of ``data.seed=7`` (not the main dataset), gamma in {0.5 ... 0.99} with tau = 0.7, and tau in
{0.5 ... 0.95}. The appendix's procedure: the tau curve of each approach is run at the best gamma
of its gamma curve (:func:`chosen_gammas`: highest mean success, then Spearman; the paper's gamma,
VF 0.98 and VF_quasi 0.93, until the gamma curve has runs), and the best tau of that curve
completes the choice (:func:`selection`, listed in the markdown). Each sweep is one
``offline_vf_jepa.py -m +sweep=NAME`` multirun; finished runs are skipped by the recipe itself.
All sweeps share one run directory per (approach, gamma, tau, scale, seed), so the point where
the gamma and tau curves meet (tau = 0.7 at the chosen gamma) is trained once.
The figure (``results/tau_gamma.png``) has the appendix's two panels (success against gamma and
tau) and below them the value quality of the same runs; ``results/tau_gamma.md`` lists the numbers
and, per curve, whether the best point is told apart from the runner-up (:func:`runner_up_gap`:
a two-proportion z over the pooled episodes; |z| < 1.96 asks for more seeds of those two points).
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
from collections import defaultdict
from pathlib import Path

from torchrl_jepa import compat
from torchrl_jepa.approaches import get_approach
from torchrl_jepa.metrics import pooled_successes, two_proportion_z
from torchrl_jepa.objectives.value_distance import PAPER_HYPERPARAMETERS

ROOT = Path(__file__).resolve().parent
SWEEPS = ("gamma", "tau_vf", "tau_vf_quasi")
GAMMA_SWEEP_TAU = 0.7  # recipes/config/sweep/gamma.yaml


def sweep_params(name: str) -> dict[str, list[str]]:
    """The ``hydra.sweeper.params`` of a sweep config, each value list split on commas."""
    from hydra import compose, initialize_config_dir

    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "config"), version_base="1.3"):
        cfg = compose("offline_vf_jepa", overrides=[f"+sweep={name}"], return_hydra_config=True)
    return {k: str(v).split(",") for k, v in cfg.hydra.sweeper.params.items()}


def sweep_jobs(name: str, seeds: int = 1, extra: list[str] | None = None) -> list[list[str]]:
    """The override lists of every job the multirun of sweep ``name`` launches."""
    params = sweep_params(name)
    params["seed"] = [str(s) for s in range(seeds)]
    keys = list(params)
    return [
        [f"+sweep={name}", *(extra or []), *(f"{k}={v}" for k, v in zip(keys, values, strict=True))]
        for values in itertools.product(*(params[k] for k in keys))
    ]


def prepare_dataset(name: str, scale: str) -> Path:
    """Generate the sweep's dataset once, before parallel jobs could race to write it."""
    from hydra import compose, initialize_config_dir

    from torchrl_jepa.experiment import dataset_path, load_config, make_dataset
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "config"), version_base="1.3"):
        cfg = compose("offline_vf_jepa", overrides=[f"+sweep={name}", f"scale={scale}"])
    run = load_config(cfg)
    make_dataset(run)
    return dataset_path(run)


TAU_SWEEPS = {"tau_vf": "VF", "tau_vf_quasi": "VF_quasi"}


def multirun_command(
    name: str, args: argparse.Namespace, gammas: dict[str, float] | None = None
) -> list[str]:
    """The multirun of sweep ``name``; a tau sweep runs at ``gammas[approach]`` if given (the
    gamma curve's choice), else at its config's gamma (the paper's)."""
    cmd = [sys.executable, str(ROOT / "offline_vf_jepa.py"), "-m", f"+sweep={name}"]
    cmd += [f"scale={args.scale}", f"seed={','.join(str(s) for s in range(args.seeds))}"]
    if name in TAU_SWEEPS and gammas and TAU_SWEEPS[name] in gammas:
        cmd += [f"train.loss.value.gamma={gammas[TAU_SWEEPS[name]]}"]
    cmd += ["logger=csv", "eval.plots=false"]
    if args.launcher == "joblib":
        threads = max(1, 2 // args.jobs)
        cmd += ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.jobs}"]
        cmd += [f"train.threads={threads}"]
    return cmd + list(args.extra)


def collect(outputs: Path, scale: str | None = None) -> list[dict]:
    """Finished sweep runs under ``outputs`` (``.../metrics.json``) as flat records (only those
    of ``scale`` if given: a figure never mixes budgets)."""
    records = []
    for path in sorted(outputs.glob("**/metrics.json")):
        try:
            m = json.loads(path.read_text())
        except json.JSONDecodeError:
            continue  # a run being written: not finished
        value = compat.renamed_keys(m["config"])["train"]["loss"]["value"]
        records.append(
            {
                "approach": m["approach"],
                "gamma": value["gamma"],
                "tau": value["expectile"],
                "seed": m["seed"],
                "success": m["mpc"]["success_rate"],
                "spearman": m.get("value_quality", {}).get("spearman"),
                "episodes": m["mpc"]["episodes"],
                "scale": m["scale"],
            }
        )
    return [r for r in records if scale is None or r["scale"] == scale]


def on_curve(record: dict, sweep: str, tau_gammas: dict[str, float] | None = None) -> bool:
    """Whether a run is a point of the gamma curve (tau = 0.7) or of the tau curve (at
    ``tau_gammas[approach]``, default the paper's gamma); the run at (that gamma, 0.7) is a
    point of both."""
    if sweep == "gamma":
        return record["tau"] == GAMMA_SWEEP_TAU
    gamma = (tau_gammas or {}).get(record["approach"])
    if gamma is None:
        gamma = PAPER_HYPERPARAMETERS[get_approach(record["approach"]).value_distance]["gamma"]
    return record["gamma"] == gamma


def curve_points(
    records: list[dict], sweep: str, key: str, tau_gammas: dict[str, float] | None = None
) -> dict[str, dict[float, list]]:
    """``{approach: {x: [runs]}}`` of one curve (x = gamma or tau) with ``key`` measured."""
    groups: dict[str, dict[float, list]] = defaultdict(lambda: defaultdict(list))
    for r in records:
        if on_curve(r, sweep, tau_gammas) and r.get(key) is not None:
            groups[r["approach"]][float(r[sweep])].append(r)
    return groups


def _best(by_x: dict[float, list]) -> float:
    """The x of the highest mean success (ties: the higher mean Spearman)."""

    def score(x):
        runs = by_x[x]
        rho = [r["spearman"] for r in runs if r.get("spearman") is not None]
        return (sum(r["success"] for r in runs) / len(runs), sum(rho) / len(rho) if rho else 0.0)

    return max(by_x, key=score)


pooled = pooled_successes  # (successes, episodes) of runs, episodes pooled over seeds


def runner_up_gap(by_x: dict[float, list]) -> tuple[float, float, float] | None:
    """``(best x, runner-up x, z)`` of a curve: the two-proportion z statistic of their success
    rates with each point's episodes pooled over seeds (None with fewer than two points). With
    |z| < 1.96 the two are within noise, and the appendix's procedure asks for more seeds."""
    if len(by_x) < 2:
        return None

    best = _best(by_x)
    second = _best({x: runs for x, runs in by_x.items() if x != best})
    return best, second, two_proportion_z(*pooled(by_x[best]), *pooled(by_x[second]))


def chosen_gammas(records: list[dict]) -> dict[str, float]:
    """Per approach, the best gamma of its gamma curve (approaches without one are left out)."""
    return {a: _best(by_x) for a, by_x in curve_points(records, "gamma", "success").items()}


def selection(records: list[dict]) -> dict[str, dict[str, float]]:
    """Per approach, the appendix's choice: the gamma curve's best gamma and the best tau of the
    tau curve at it (tau = 0.7 while that curve has no other point)."""
    gammas = chosen_gammas(records)
    taus = curve_points(records, "tau", "success", gammas)
    return {a: {"gamma": g, "expectile": _best(taus[a])} for a, g in gammas.items() if a in taus}


def curves(records: list[dict]) -> tuple[tuple[str, str, dict[str, float]], ...]:
    """``(sweep, title, tau_gammas)`` of the two panels."""
    gammas = chosen_gammas(records)
    at = ", ".join(f"{a}: gamma {g:g}" for a, g in sorted(gammas.items())) or "the paper's gamma"
    return (("gamma", "gamma (tau = 0.7)", gammas), ("tau", f"tau ({at})", gammas))


def plot(records: list[dict], path: Path) -> Path:
    """The appendix figure: success vs gamma (tau = 0.7) and vs tau (paper's gamma), with the
    value quality (Spearman of -V against the true distance) of the same runs below.

    Error bars: success, the 95 % Wilson interval of each point's episodes pooled over its seeds;
    Spearman, the std over seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from torchrl_jepa.metrics import wilson_interval

    fig, axes = plt.subplots(2, 2, figsize=(10, 7), sharex="col", sharey="row")
    for col, (sweep, title, gammas) in enumerate(curves(records)):
        for row, key in enumerate(("success", "spearman")):
            ax = axes[row, col]
            groups = curve_points(records, sweep, key, gammas)
            for approach, by_x in sorted(groups.items()):
                xs = sorted(by_x)
                values = [[r[key] for r in by_x[x]] for x in xs]
                mean = np.array([np.mean(v) for v in values])
                fewest, most = min(map(len, values)), max(map(len, values))
                seeds = f"{fewest}-{most}" if fewest < most else str(most)
                seeds += " seeds" if most > 1 else " seed"
                if key == "success":  # the binomial interval of each point's pooled episodes
                    lo_hi = [wilson_interval(*pooled(by_x[x])) for x in xs]
                    err = np.abs(np.array(lo_hi).T - mean)
                    label = f"{approach} ({seeds}, 95 % CI)"
                else:  # the spread over seeds (0 for a point of one seed)
                    err = np.array([np.std(v) for v in values])
                    label = f"{approach} ({seeds})"
                ax.errorbar(xs, mean, yerr=err, fmt="o-", capsize=3, label=label)
            if not groups:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes)
            else:
                ax.legend(fontsize=8)
            if row == 0:
                ax.set_title(title)
                ax.set_ylim(0, 1)
            else:
                ax.set_xlabel("gamma" if sweep == "gamma" else "tau (expectile)")
    axes[0, 0].set_ylabel("planning success (WS)")
    axes[1, 0].set_ylabel("value quality (Spearman)")
    scales = sorted({r["scale"] for r in records})
    episodes = sorted({r["episodes"] for r in records})
    fig.suptitle(
        f"tau/gamma sweep, scale={','.join(scales) or '-'},"
        f" {','.join(map(str, episodes)) or '-'} episodes per run"
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def noise_lines(records: list[dict]) -> list[str]:
    """Per curve, whether its best point is told apart from the runner-up (:func:`runner_up_gap`)."""
    lines = []
    for sweep, _, gammas in curves(records):
        for approach, by_x in sorted(curve_points(records, sweep, "success", gammas).items()):
            gap = runner_up_gap(by_x)
            if gap is None:
                continue
            best, second, z = gap
            seeds = f"{len(by_x[best])} and {len(by_x[second])} seed(s)"
            verdict = "resolved" if abs(z) >= 1.96 else "within noise: more seeds"
            lines.append(
                f"- {approach}, {sweep}: best {best:g} vs runner-up {second:g}, z = {z:.2f}"
                f" ({seeds}): {verdict}"
            )
    if not lines:
        return []
    return ["## best against runner-up (two-proportion z, episodes pooled over seeds)", "",
            *lines, ""]  # fmt: skip


def write_markdown(records: list[dict], path: Path) -> Path:
    """The sweep's numbers as markdown tables, one per curve (mean over seeds)."""
    lines = ["# tau/gamma sweep (WS, data.seed=7)", ""]
    for sweep, title, gammas in curves(records):
        lines += [f"## {title}", "", f"| approach | {sweep} | seeds | success | Spearman |"]
        lines.append("|---|---|---|---|---|")
        for approach, by_x in sorted(curve_points(records, sweep, "success", gammas).items()):
            for x in sorted(by_x):
                runs = by_x[x]
                success = sum(r["success"] for r in runs) / len(runs)
                rho = [r["spearman"] for r in runs if r.get("spearman") is not None]
                rho_text = f"{sum(rho) / len(rho):.3f}" if rho else "n/a"
                lines.append(f"| {approach} | {x:g} | {len(runs)} | {success:.2f} | {rho_text} |")
        lines.append("")
    chosen = selection(records)
    if chosen:
        lines += ["## selected (train.value_defaults)", ""]
        lines += [f"- {a}: gamma {c['gamma']:g}, expectile {c['expectile']:g}"
                  for a, c in sorted(chosen.items())]  # fmt: skip
        lines.append("")
    lines += noise_lines(records)
    scales = sorted({r["scale"] for r in records})
    lines.append(f"scale={','.join(scales) or '-'}; success over each run's evaluation episodes.")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text("\n".join(lines) + "\n")
    tmp.replace(path)
    return path


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--scale", default="table", help="the runs' scale (Table 2's budget)")
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--launcher", choices=("basic", "joblib"), default="basic")
    parser.add_argument("--jobs", type=int, default=2, help="joblib parallel jobs")
    parser.add_argument("--sweeps", nargs="+", choices=SWEEPS, default=list(SWEEPS))
    parser.add_argument("--outputs", type=Path, default=Path("outputs/sweeps"))
    parser.add_argument("--figure", type=Path, default=Path("results/tau_gamma.png"))
    parser.add_argument("--dry-run", action="store_true", help="print the jobs, launch nothing")
    parser.add_argument("--plot-only", action="store_true")
    parser.add_argument("extra", nargs="*", help="extra overrides for every run (key=value)")
    args = parser.parse_args(argv)
    if args.seeds < 1:
        parser.error(f"--seeds must be >= 1, got {args.seeds}")
    if not args.plot_only:
        for name in args.sweeps:  # the gamma sweep first: the tau sweeps run at its choice
            cmd = multirun_command(name, args, chosen_gammas(collect(args.outputs, args.scale)))
            jobs = sweep_jobs(name, args.seeds)
            print(f"{name}: {len(jobs)} jobs\n  {' '.join(cmd)}")
            if args.dry_run:
                for job in jobs:
                    print("   ", " ".join(job))
                continue
            print(f"  data: {prepare_dataset(name, args.scale)}")
            subprocess.run(cmd, check=True)
    if args.dry_run:
        return
    records = collect(args.outputs, args.scale)
    table = write_markdown(records, args.figure.with_suffix(".md"))
    print(f"{len(records)} finished runs -> {plot(records, args.figure)}, {table}")


if __name__ == "__main__":
    main()
