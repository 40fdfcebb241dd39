"""Table 2 from one command: launch the missing runs of ``offline_vf_jepa.py``, render the table.

    python recipes/reproduce_table.py                                  # all of Table 2, scale=table
    python recipes/reproduce_table.py tasks=[wb] approaches=[VF_quasi,VF,pred_VCReg] seeds=3
    python recipes/reproduce_table.py launcher=joblib jobs=2           # 2 runs at a time
    python recipes/reproduce_table.py launcher=submitit_slurm launcher.params.partition=cpu
    python recipes/reproduce_table.py dry_run=true                     # print what would run
    python recipes/reproduce_table.py render_only=true                 # table from finished runs

The (task, approach, seed) jobs whose run directory already holds a parseable ``metrics.json``
are dropped; the others are grouped into Cartesian products (task x approach x seed) that cover
exactly the pending jobs, and each group is launched as ONE hydra multirun of the recipe through
hydra's launcher plugins (basic, joblib, submitit_slurm; see ``config/launcher/``). Re-running the
command after an interruption launches only what is still missing, and the recipe resumes each
interrupted run from its checkpoint. The runs named in ``ladders`` then get their attribution
ladder (``diagnose_planning.py``; skipped where one exists). Then ``<results>/table2.md`` and
``<results>/table2.png`` are written (see ``torchrl_jepa.experiment.table``), also when some runs
failed (the exit status is then 1), and with ``readme=README.md`` the short table into that
README's ``table2`` block.

Options (``config/reproduce_table.yaml``): ``tasks``, ``approaches`` (rows in Table-1 order),
``seeds`` (n: seeds 0..n-1), ``scale`` and ``logger`` (the recipe's groups, passed on to every run),
``launcher`` (basic | joblib | submitit_slurm), ``jobs`` (joblib's n_jobs), ``threads_per_job``,
``ladders`` / ``ladder_seed``, ``outputs``, ``results``, ``readme``, ``grouping`` (task |
exact), ``dry_run``, ``render_only``, ``curve`` (false: no training-length curve points,
``eval.curve_steps=[]``), ``prepare_data`` and ``extra``, overrides for every run, quoted for
hydra's grammar:
``'extra=["data.root=/scratch/datasets","eval.plots=false"]'``. The launch blocks until each
multirun is done (with SLURM: until its job array finishes); ``render_only=true`` re-renders any
time.
"""

from __future__ import annotations

import dataclasses
import os
import shlex
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path
from typing import Any

import hydra
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf

from torchrl_jepa.device import available_cores
from torchrl_jepa.experiment.cli import expected_errors_exit
from torchrl_jepa.experiment.config import ConfigError, stored_config
from torchrl_jepa.experiment.resolvers import register_config_resolvers
from torchrl_jepa.experiment.table import (
    APPROACH_ORDER,
    Variant,
    finished,
    hydra_run_dir,
    load_ladder,
    parse_column,
    replace_summary,
    write_table,
)
from torchrl_jepa.experiment.table.commands import (
    check_extra,
    launcher_overrides,
    override_value,
    shell_line,
    thread_env,
    threads_for,
)
from torchrl_jepa.experiment.table.jobs import (
    Group,
    Job,
    all_jobs,
    extra_columns_asked,
    group_jobs,
    job_overrides,
    job_run_dir,
    ladders_asked,
    ordered,
    ordered_columns,
    pending_jobs,
    seed_list,
    table_jobs,
    variants_asked,
)

register_config_resolvers()

RECIPE = Path(__file__).resolve().parent / "offline_vf_jepa.py"
LADDER = Path(__file__).resolve().parent / "diagnose_planning.py"
CONFIG_DIR = Path(__file__).resolve().parent / "config"
# the job planning and command lines live in torchrl_jepa.experiment.table.jobs / .commands;
# re-exported for scripts and tests
__all__ = [
    "Group",
    "Job",
    "Plan",
    "all_jobs",
    "build_command",
    "check_extra",
    "finished",
    "group_jobs",
    "launcher_overrides",
    "override_value",
    "pending_jobs",
    "plan_of",
    "threads_for",
    "variants_asked",
]


def known_approaches() -> list[str]:
    """Table 1's approaches in its order, then any other approach config of the recipe."""
    others = sorted(p.stem for p in (CONFIG_DIR / "approach").glob("*.yaml"))
    return [*APPROACH_ORDER, *(a for a in others if a not in APPROACH_ORDER)]


# ------------------------------------------------------------------------------------ commands
def build_command(
    group: Group,
    *,
    scale: str,
    outputs: str | os.PathLike,
    threads: int,
    logger: str,
    launcher: Sequence[str],
    extra: Sequence[str],
    sweep_dir: str | os.PathLike,
    python: str = sys.executable,
) -> list[str]:
    """The ``offline_vf_jepa.py -m ...`` command of one group (a list for ``subprocess``)."""
    outputs = str(outputs)
    return [
        python,
        str(RECIPE),
        "-m",
        "task=" + ",".join(group.tasks),
        "approach=" + ",".join(group.approaches),
        "seed=" + ",".join(map(str, group.seeds)),
        f"scale={scale}",
        f"logger={logger}",
        f"train.threads={threads}",
        "run_dir=" + override_value(hydra_run_dir(outputs, group.variant)),
        "hydra.sweep.dir=" + override_value(str(sweep_dir)),
        "hydra.sweep.subdir=${task.name}/${approach.name}/seed${seed}",
        *launcher,
        *group.overrides,
        *map(str, extra),
    ]


# ------------------------------------------------------------------------------------ main
def recipe_config(
    column: str,
    approach: str,
    scale: str,
    extra: Sequence[str],
    variant: Variant | None = None,
) -> DictConfig:
    """The recipe's composed config of one run of ``column`` (its task and layout mode), with
    ``variant``'s overrides (the same config directory as this app)."""
    from hydra import compose

    task, _ = parse_column(column)
    overrides = [f"task={task}", f"approach={approach}", f"scale={scale}"]
    overrides += [*job_overrides(column, variant), *map(str, extra)]
    return compose(config_name="offline_vf_jepa", overrides=overrides)


def prepare_datasets(
    pending: Sequence[Job],
    scale: str,
    extra: Sequence[str],
    dry_run: bool,
    variants: Sequence[Variant] = (),
):
    """Validate each run kind's config and generate its dataset if missing, one at a time, so
    that parallel runs never generate (and replace) the same dataset concurrently."""
    from torchrl_jepa.experiment import dataset_path, load_config, make_dataset

    by_name = {v.name: v for v in variants}
    kinds, paths = set(), set()
    for job in pending:
        if (job.task, job.variant) in kinds:
            continue
        kinds.add((job.task, job.variant))
        run = load_config(
            recipe_config(job.task, job.approach, scale, extra, by_name.get(job.variant))
        )
        path = dataset_path(run).resolve()
        if path in paths:
            continue
        paths.add(path)
        if path.exists():
            print(f"dataset {job.task}: {path} (present)")
        elif dry_run:
            print(f"dataset {job.task}: {path} (missing: generated before the launch)")
        else:
            print(f"dataset {job.task}: generating {path}", flush=True)
            make_dataset(run)


def move_invalid_metrics(pending: Sequence[Job], outputs: Path, scale_name: str, dry_run: bool):
    """A pending run with an unparseable metrics.json: move the file aside, or the recipe would
    take the run as finished (it checks only that the file exists) and fail to read it."""
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    for job in pending:
        path = job_run_dir(outputs, job, scale_name) / "metrics.json"
        if path.exists():
            print(f"{'would move' if dry_run else 'moving'} unparseable {path} aside")
            if not dry_run:
                os.replace(path, path.with_name(f"metrics.json.invalid-{stamp}"))


@dataclass(frozen=True)
class Plan:
    """The table's options, validated: its columns, rows, seeds and the runs they ask."""

    columns: list[str]
    approaches: list[str]
    seeds: list[int]
    extra_columns: dict[str, list[str]]
    variants: list[Variant]
    extra: list[str]  # overrides passed to every run
    ladders: list[Job] = dataclasses.field(default_factory=list)  # runs to diagnose after

    @property
    def jobs(self) -> list[Job]:
        return table_jobs(
            self.columns, self.approaches, self.seeds, self.extra_columns, self.variants
        )


def _container(node: Any) -> dict:
    """A mapping option as a plain dict (null: empty)."""
    return OmegaConf.to_container(node, resolve=True) if node else {}


def plan_of(cfg: DictConfig) -> Plan:
    """The :class:`Plan` of the options; a bad option raises a :class:`ConfigError` naming it."""
    try:
        columns = ordered_columns(cfg.tasks, cfg.layout)
        approaches = ordered(cfg.approaches, known_approaches(), "approaches")
        seeds = seed_list(cfg.seeds if isinstance(cfg.seeds, int) else list(cfg.seeds))
        extra = [str(e) for e in cfg.extra]
        check_extra(extra)
        extra_columns = _container(cfg.extra_columns)
        for column, names in extra_columns.items():
            ordered(names, known_approaches(), f"approaches of extra_columns.{column}")
        variants = _container(cfg.variants)
        for spec in variants.values():
            ordered([spec.get("approach")], known_approaches(), "variant approach")
        ladders = _container(cfg.ladders)
        for column, names in ladders.items():
            ordered(names, known_approaches(), f"approaches of ladders.{column}")
        plan = Plan(
            columns,
            approaches,
            seeds,
            extra_columns_asked(extra_columns, columns, approaches),
            variants_asked(variants, columns, approaches),
            extra if cfg.curve else ["eval.curve_steps=[]", *extra],
        )
        return dataclasses.replace(
            plan, ladders=ladders_asked(ladders, plan.jobs, seed_list([cfg.ladder_seed])[0])
        )
    except ValueError as err:
        raise ConfigError(str(err)) from None


def readme_of(option: str | None) -> Path | None:
    """The README whose ``table2`` block gets the short table (None: none); checked before
    anything runs, so a long launch never ends on a README it cannot write into."""
    if option is None:
        return None
    path = Path(option).expanduser().resolve()
    try:
        replace_summary(path.read_text(), "")
    except (OSError, ValueError) as err:
        raise ConfigError(f"readme={option}: {err}") from None
    return path


def describe(job: Job) -> str:
    return f"task={job.task} approach={job.approach} seed={job.seed}" + (
        f" variant={job.variant}" if job.variant else ""
    )


def run_ladders(
    jobs: Sequence[Job], outputs: Path, scale_name: str, dry_run: bool
) -> list[tuple[list[str], int]]:
    """``diagnose_planning.py`` on each asked run that has finished and has no ladder yet (in a
    dry run: the commands); returns the failed ones."""
    env = thread_env(available_cores())
    failed = []
    for i, job in enumerate(jobs):
        run_dir = job_run_dir(outputs, job, scale_name)
        if load_ladder(run_dir) is not None:
            print(f"ladder {i + 1}/{len(jobs)} ({describe(job)}): present")
            continue
        if not dry_run and not finished(run_dir):
            print(f"ladder {i + 1}/{len(jobs)} ({describe(job)}): its run has not finished")
            continue
        command = [sys.executable, str(LADDER), str(run_dir)]
        print(f"ladder {i + 1}/{len(jobs)} ({describe(job)}):\n  {shell_line(command, env)}")
        if not dry_run:
            rc = subprocess.run(command, env={**os.environ, **env}).returncode
            if rc != 0:
                failed.append((command, rc))
                print(f"ladder {i + 1} exited with status {rc}", flush=True)
    return failed


@hydra.main(config_path="config", config_name="reproduce_table", version_base="1.3")
@expected_errors_exit
def main(cfg: DictConfig) -> None:
    plan = plan_of(cfg)
    outputs = Path(cfg.outputs).expanduser().resolve()
    results = Path(cfg.results).expanduser().resolve()
    launcher = OmegaConf.to_container(cfg.launcher, resolve=True)
    choices = HydraConfig.get().runtime.choices
    scale, logger = choices["scale"], choices["logger"]  # the recipe's options of these groups
    scale_name = cfg.scale.scale_name
    command_line = shlex.join(["python", "recipes/reproduce_table.py", *sys.argv[1:]])
    readme = readme_of(cfg.readme)

    jobs = plan.jobs
    pending = pending_jobs(jobs, outputs, scale_name)
    if cfg.render_only and jobs and len(pending) == len(jobs):
        raise ConfigError(
            f"render_only=true: {outputs} holds none of the {len(jobs)} finished runs of this"
            f" table ({'no such folder' if not outputs.is_dir() else 'no metrics.json'}): check"
            f" outputs=...; {cfg.results} and the README are left as they are"
        )
    print(
        f"Table 2 at scale={scale} (run dirs {outputs}/<task>-<layout>/<approach>/"
        f"{scale_name}[-<variant>]-seed<seed>): {len(jobs)} jobs,"
        f" {len(jobs) - len(pending)} finished, {len(pending)} to run"
    )
    failed: list[tuple[list[str], int]] = []
    if not cfg.render_only and pending:
        for job in pending:
            print(f"  to run: {describe(job)}")
        threads = threads_for(launcher, cfg.jobs, cfg.threads_per_job, available_cores())
        env = thread_env(threads)
        stamp = datetime.now().strftime("%Y-%m-%d_%H-%M-%S")
        groups = group_jobs(pending, cfg.grouping, plan.variants)
        commands = [
            build_command(
                group,
                scale=scale,
                outputs=outputs,
                threads=threads,
                logger=logger,
                launcher=launcher_overrides(launcher),
                extra=plan.extra,
                sweep_dir=outputs / "multirun" / f"{stamp}-{i}",
            )
            for i, group in enumerate(groups)
        ]
        move_invalid_metrics(pending, outputs, scale_name, cfg.dry_run)
        if cfg.prepare_data:
            prepare_datasets(pending, scale, plan.extra, cfg.dry_run, plan.variants)
        for i, (group, command) in enumerate(zip(groups, commands, strict=True)):
            to_run = len(set(group.jobs) & set(pending))
            skipped = len(group.jobs) - to_run
            print(
                f"multirun {i + 1}/{len(groups)} ({len(group.jobs)} jobs, {to_run} to run"
                + (f", {skipped} finished, skipped by the recipe" if skipped else "")
                + f"; launcher {launcher['name']}, {threads} thread(s) per run):"
                + f"\n  {shell_line(command, env)}",
                flush=True,
            )
            if cfg.dry_run:
                continue
            rc = subprocess.run(command, env={**os.environ, **env}).returncode
            if rc != 0:
                failed.append((command, rc))
                print(f"multirun {i + 1} exited with status {rc}", flush=True)
    if not cfg.render_only and plan.ladders:
        failed += run_ladders(plan.ladders, outputs, scale_name, cfg.dry_run)
    if cfg.dry_run:
        print("dry run: nothing launched, nothing written")
        return

    def expected(column: str, approach: str, seed: int, variant: Variant | None = None) -> dict:
        """The config the table asks of one run: what its command composes."""
        overrides = [f"seed={seed}", *plan.extra]
        return stored_config(recipe_config(column, approach, scale, overrides, variant))

    md, png, table = write_table(
        outputs, results, plan.columns, plan.approaches, plan.seeds, scale_name,
        command=command_line, expected=expected, extra_columns=plan.extra_columns,
        variants=plan.variants, readme=readme,
    )  # fmt: skip
    cells = {**table.cells, **table.variant_cells}
    for (row, column), cell in cells.items():
        for seed, diffs in cell.off_settings.items():
            print(f"left out {row}/{column} seed {seed}: not at the table's settings: "
                  + "; ".join(diffs))  # fmt: skip
    missing = [(r, c) for (r, c), cell in cells.items() if cell.n < len(cell.seeds_asked)]
    print(f"wrote {md} and {png}" + (f", and the short table into {readme}" if readme else ""))
    print(md.read_text())
    if missing:
        print(
            f"{len(missing)} cell(s) lack seeds: "
            + ", ".join(
                f"{r}/{c} ({cells[r, c].n}/{len(cells[r, c].seeds_asked)})" for r, c in missing
            )
        )
    if failed:
        print(
            f"{len(failed)} multirun(s) or ladder(s) failed; re-run the same command to retry"
            " the missing ones"
        )
        raise SystemExit(1)


if __name__ == "__main__":
    main()
