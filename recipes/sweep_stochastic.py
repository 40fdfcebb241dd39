"""The stochastic Wall experiment (issue #41, the paper's conclusion), its report and figure.

    python recipes/sweep_stochastic.py --stage ceiling    # the planner's ceiling at sigma 0, 1, 2 (minutes)
    python recipes/sweep_stochastic.py                    # stage noise: 4 approaches x sigma 1, 2; seed 0
    python recipes/sweep_stochastic.py --stage seeds      # seeds 1, 2 where the approaches separate most
    python recipes/sweep_stochastic.py --stage door       # the optimism variant (a door closed, unseen)
    python recipes/sweep_stochastic.py --stage ladders    # a ladder per approach at the highest sigma
    python recipes/sweep_stochastic.py --dry-run          # print the commands, run nothing
    python recipes/sweep_stochastic.py --render-only      # results/stochastic.{md,png} from finished runs

The paper's conclusion: "Prediction-based methods are indeed expected to be more robust to
stochasticity ... whereas our IQL approach is known to be biased in random environments" (an
expectile τ → 1 estimates the best reachable outcome, not the expected one). The experiment, on WB
with its fixed layout at ``--scale`` (Table 2's budget):

* **ceiling**: the ladder's row (a) (true dynamics + true geodesic) at each σ, no training:
  what planning can reach at all. Measured (AMD EPYC, AVX2; 50 episodes): σ 0 / 1 / 2 / 3 px →
  1.00 / 1.00 / 0.78 / 0.48 with the expected cost, 1.00 / 1.00 / 0.82 / 0.46 with the mean path;
  hence the default levels 1 (the noise alone costs nothing) and 2 (it costs a fifth).
* **noise**: VF, VF_quasi (IQL), Regressive and pred_VCReg at ``task.noise`` σ in ``--noise`` px
  (Gaussian noise on every executed step, in the data and the evaluation alike), seed 0. σ = 0 is
  Table 2's own cells (``--table-runs``), never rerun.
* **seeds**: seeds 1 and 2 of the four at the σ where their drops from σ = 0 are the furthest
  apart (:func:`separating_level`).
* **door**: ``task.door_closed`` p (``--door``): the door is closed, unseen, in a fraction p of
  the trajectories and episodes. VF_quasi at the expectiles ``--expectiles`` and pred_VCReg; the
  value quality against the optimistic (door-open) and, where the run has it, the expected value.
* **ladders**: ``recipes/diagnose_planning.py`` on the seed-0 run of each approach at the highest σ.

Each run is one ``offline_vf_jepa.py`` call (finished runs are skipped), in
``<outputs>/<task label>/<approach>/<scale>[-tau<τ>]-seed<k>`` (the label names σ and p, e.g.
``wb-fixed-noise1``), ``--jobs`` at a time with one thread each. The report reads every finished run
under ``--outputs`` and ``--table-runs`` whose directory has that name pattern, so the runs of
other variants (``table-paper_iqe-seed0``) are never mixed in.

``results/stochastic.md`` has success (95 % interval over the pooled episodes) and Spearman per
approach and σ, each approach's drop from σ = 0 with its z, and the hypothesis checked pair by pair
(:func:`robustness_gaps`: an IQL approach's drop minus a prediction-based one's, z over the four
proportions); ``results/stochastic.png`` draws success and value quality against σ and the door
variant beside them.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from torchrl_jepa.experiment.stochastic import (
    APPROACHES,
    Job,
    collect,
    door_jobs,
    noise_curves,
    noise_jobs,
    plot,
    separating_level,
    write_markdown,
)
from torchrl_jepa.experiment.table.run_files import load_ladder, load_metrics
from torchrl_jepa.io import atomic_write_json
from torchrl_jepa.metrics import wilson_interval

ROOT = Path(__file__).resolve().parent

STAGES = ("ceiling", "noise", "seeds", "door", "ladders")


def prepare_dataset(job: Job, scale: str) -> Path:
    """Generate a job's dataset once, before parallel runs could race to write it."""
    from torchrl_jepa.experiment import dataset_path, make_dataset

    run = _compose(job, scale)
    make_dataset(run)
    return dataset_path(run)


def _compose(job: Job, scale: str):
    """The validated run config of ``job`` (its recipe overrides at ``scale``)."""
    from hydra import compose, initialize_config_dir

    from torchrl_jepa.experiment import load_config
    from torchrl_jepa.experiment.resolvers import register_config_resolvers

    register_config_resolvers()
    overrides = [o for o in job.overrides(Path("outputs"), scale) if not o.startswith("run_dir")]
    with initialize_config_dir(config_dir=str(ROOT / "config"), version_base="1.3"):
        return load_config(compose("offline_vf_jepa", overrides=overrides))


def launch(jobs: list[Job], args: argparse.Namespace) -> None:
    """Run the unfinished jobs, ``args.jobs`` at a time (datasets prepared first, in turn)."""
    todo = [j for j in jobs if load_metrics(j.run_dir(args.outputs, args.scale)) is None]
    print(f"{len(jobs)} runs, {len(jobs) - len(todo)} finished, {len(todo)} to run")
    commands = [[sys.executable, str(ROOT / "offline_vf_jepa.py"),
                 *j.overrides(args.outputs, args.scale), *args.extra] for j in todo]  # fmt: skip
    for command in commands:
        print("  " + " ".join(command[1:]))
    if args.dry_run or not todo:
        return
    for label, job in {j.label: j for j in todo}.items():
        print(f"  data {label}: {prepare_dataset(job, args.scale)}")
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        codes = list(pool.map(lambda c: subprocess.run(c, check=False).returncode, commands))
    failed = [j for j, code in zip(todo, codes, strict=True) if code]
    if failed:
        raise SystemExit(f"{len(failed)} run(s) failed: {failed}")


def ceiling(levels: list[float], scale: str, episodes: int = 50) -> list[dict]:
    """The planner's ceiling at each σ (0 and ``levels``): the ladder's row (a), true dynamics
    + the true geodesic, no learned part, at the table's planner budget on the evaluation
    problems. Two planners per σ > 0: the expected cost over noise particles
    (:mod:`~torchrl_jepa.tasks.wall.particles`, the ladder's) and the mean path (the
    deterministic simulator), both executed in the noisy env."""
    from torchrl_jepa.envs.latent import LatentGoalEnv
    from torchrl_jepa.experiment import build_planner
    from torchrl_jepa.planners.mpc import evaluate
    from torchrl_jepa.tasks.wall import oracles, particles

    out = []
    for sigma in [0.0, *levels]:
        job = Job("VF", noise=sigma)
        run = _compose(job, scale)
        task, mean = run.task, (oracles.read_wall_state, oracles.TrueWallDynamics(run.task.action_bound),
                                oracles.STATE_DIM, oracles.GeodesicCost())  # fmt: skip
        planners = {"mean path": mean}
        if sigma > 0:
            planners["expected cost"] = (
                particles.ParticleWallState(),
                particles.NoisyWallDynamics(task.action_bound, sigma),
                particles.particle_state_dim(particles.PARTICLES),
                particles.ParticleCost(oracles.GeodesicCost()),
            )
        for name, (read, dynamics, dim, cost) in planners.items():
            env = LatentGoalEnv(dynamics, cost, latent_dim=dim, action_dim=task.action_dim,
                                action_bound=task.action_bound)  # fmt: skip
            result = evaluate(task, read, build_planner(run, env, run.seed), episodes=episodes,
                              replan_every=run.eval.replan_every, seed=run.eval.seed,
                              chunk=run.eval.chunk)  # fmt: skip
            k = int(result.success.sum())
            out.append({"noise": sigma, "planner": name, "success": k / episodes,
                        "ci95": list(wilson_interval(k, episodes)), "episodes": episodes})  # fmt: skip
            print(f"  sigma {sigma:g}, {name}: success {k / episodes:.2f}")
    return out


def ladder_commands(records: list[dict]) -> list[list[str]]:
    """``diagnose_planning.py`` on the seed-0 run of each approach at the highest σ (those
    without a ladder)."""
    curves = noise_curves(records)
    top = max((x for c in curves.values() for x in c), default=0.0)
    runs = [r for a in APPROACHES for r in curves[a].get(top, []) if r["seed"] == 0]
    return [
        [sys.executable, str(ROOT / "diagnose_planning.py"), str(r["run_dir"]), "--no-fp32"]
        for r in runs
        if top > 0 and load_ladder(r["run_dir"]) is None
    ]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--stage", choices=STAGES, default="noise")
    parser.add_argument("--scale", default="table", help="the runs' scale (Table 2's budget)")
    parser.add_argument("--noise", type=float, nargs="+", default=[1.0, 2.0], help="σ > 0 (px)")
    parser.add_argument("--door", type=float, default=0.5, help="door_closed p of stage door")
    parser.add_argument("--expectiles", type=float, nargs="+", default=[0.6, 0.9])
    parser.add_argument("--jobs", type=int, default=1, help="runs at a time (one thread each)")
    parser.add_argument("--outputs", type=Path, default=Path("outputs"))
    parser.add_argument("--table-runs", type=Path, default=Path("results/runs"),
                        help="where Table 2's sigma = 0 runs are")  # fmt: skip
    parser.add_argument("--figure", type=Path, default=Path("results/stochastic.png"))
    parser.add_argument("--dry-run", action="store_true", help="print the commands, run nothing")
    parser.add_argument("--render-only", action="store_true")
    parser.add_argument("extra", nargs="*", help="extra overrides for every run (key=value)")
    args = parser.parse_args(argv)
    if any(s <= 0 for s in args.noise):
        parser.error(f"--noise levels must be > 0 (sigma = 0 is Table 2's cells), got {args.noise}")
    if not 0 < args.door <= 1:
        parser.error(f"--door must be in (0, 1], got {args.door}")
    if any(not 0 < t < 1 for t in args.expectiles):
        parser.error(f"--expectiles must be in (0, 1), got {args.expectiles}")
    roots = [args.outputs, args.table_runs]
    ceiling_file = args.figure.with_name(f"{args.figure.stem}-ceiling.json")
    if not args.render_only:
        records = collect(roots, args.scale)
        if args.stage == "ceiling":
            if not args.dry_run:
                atomic_write_json(ceiling_file, {"rows": ceiling(args.noise, args.scale)})
        elif args.stage == "noise":
            launch(noise_jobs(args.noise, [0]), args)
        elif args.stage == "seeds":
            level = separating_level(records)
            if level is None:
                raise SystemExit(
                    "stage seeds needs stage noise's seed-0 runs and the sigma = 0 cells of all four"
                )
            print(f"the approaches separate most at sigma = {level:g}")
            launch(noise_jobs([level], [1, 2]), args)
        elif args.stage == "door":
            launch(door_jobs(args.door, args.expectiles), args)
        else:
            for command in ladder_commands(records):
                print("  " + " ".join(command[1:]))
                if not args.dry_run:
                    subprocess.run(command, check=True)
    if args.dry_run:
        return
    records = collect(roots, args.scale)
    rows = json.loads(ceiling_file.read_text())["rows"] if ceiling_file.exists() else None
    table = write_markdown(records, args.figure.with_suffix(".md"), args.scale, rows)
    print(f"{len(records)} finished runs -> {plot(records, args.figure, rows)}, {table}")


if __name__ == "__main__":
    main()
