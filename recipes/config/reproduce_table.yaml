# Table 2 from one command: every (task, approach, seed) run of recipes/offline_vf_jepa.py that is
# not finished yet, launched as hydra multiruns, then results/table2.md and results/table2.png.
#   python recipes/reproduce_table.py                                  # the whole table, scale=table
#   python recipes/reproduce_table.py tasks=[wb] approaches=[VF_quasi,VF,pred_VCReg] seeds=3
#   python recipes/reproduce_table.py launcher=joblib jobs=2           # 2 runs at a time, 1 thread each
#   python recipes/reproduce_table.py launcher=submitit_slurm launcher.params.partition=cpu
#   python recipes/reproduce_table.py dry_run=true                     # print the commands only
#   python recipes/reproduce_table.py render_only=true                 # re-render from finished runs
#   python recipes/reproduce_table.py render_only=true readme=README.md  # ... and README's short table
# `scale` and `logger` are the recipe's config groups: `scale=smoke logger=none` pick the options
# passed on to every run (their content lands under cfg.scale and cfg.logger; only
# cfg.scale.scale_name is read). `launcher` is a group too: launcher/*.yaml hold the hydra
# launcher plugin of each choice and its settings (launcher.params.*).
defaults:
  - _self_
  - scale@_group_: table  # the recipe's scale: smoke | default | table (Table 2's budget) | cpu | paper
  - logger: csv  # the recipe's logger: csv | wandb | none
  - launcher: basic  # basic (sequential) | joblib (jobs in parallel) | submitit_slurm (see launcher/)
  - override hydra/job_logging: stdout  # no log file in the launch directory

# Table 2's columns: a task in its default layout (the paper's protocol; Wall: PLDM's fixed
# layout), or <task>-<layout mode>, e.g. wb-random (a layout per trajectory, evaluated on
# held-out layouts)
tasks: [ws, wb, maze]
# the layout mode of every bare Wall column (null: the tasks' default): layout=random is
# tasks=[ws-random,wb-random]. Maze has no modes.
layout: null
# Table 1 order
approaches: [Contrastive, Regressive, pred_VCReg, pred_EMA, VF, VF_pred, VF_quasi, VF_quasi_pred, VF_VCReg, VF_VCReg_pred]
seeds: 3  # seeds 0..seeds-1 (or an explicit list, e.g. [3,4])
# beyond the paper: columns over some of the approaches (on the tasks asked; null for none)
extra_columns:
  wb-random: [pred_VCReg, VF, VF_quasi]
# labelled extra rows, never cells: an approach at the table's settings plus `overrides`, on
# `columns` x `seeds` (n: 0..n-1), in run dirs <scale>-<name>-seed<k>; `paper` the paper's
# number for it (default: its approach's Table-2 cell), `beside` the cells its row shows
# (default: its approach's); null for none
variants:
  paper_iqe:
    approach: VF_quasi
    label: "VF_quasi at the paper's IQE γ 0.93, τ 0.6"
    columns: [wb]
    seeds: 3
    overrides: [train.loss.value.gamma=0.93, train.loss.value.expectile=0.6]
  joint:
    approach: pred_VCReg
    label: "pred_VCReg trained jointly for all P = 3000 steps (no predictor-only phase)"
    columns: [wb]
    seeds: 1
    overrides: [train.steps=3000]
  two_level:
    approach: two_level
    label: "two_level: pred_VCReg's space for prediction, VF's for planning (the appendix)"
    columns: [ws]
    seeds: 3
    overrides: []
    paper: 0.60  # the appendix's WS number
    beside: [pred_VCReg, VF]  # its two levels' cells
# attribution ladders (recipes/diagnose_planning.py), run after the runs on seed `ladder_seed`
# of {column: [approaches]} (any column; null for none); table2.md shows them
ladders:
  wb: [VF_quasi, VF, pred_VCReg]
  maze: [VF_quasi, pred_VCReg]
ladder_seed: 0
jobs: 2  # parallel runs of the joblib launcher (hydra.launcher.n_jobs)
threads_per_job: null  # train.threads of each run; null: the launcher's (joblib: max(1, cores // jobs))
outputs: outputs  # root of the run directories: <outputs>/<task>-<layout>/<approach>/<scale>-seed<seed>
results: results  # where table2.md and table2.png go
# a README to write the short table into, between its <!-- table2:begin --> and
# <!-- table2:end --> lines (null: none); the repository's own README is written by
#   python recipes/reproduce_table.py render_only=true outputs=results/runs readme=README.md
readme: null
dry_run: false  # print the jobs and the exact commands, launch nothing, write nothing
render_only: false  # only render the table from the runs already finished
# task: one multirun per task over its approaches x seeds with anything missing (finished runs in
# it are reported and skipped by the recipe); exact: groups covering only the missing runs (SLURM)
grouping: task
# the training-length curve points of the scale (scale=cpu: value quality + MPC at 4 points, about
# 30 % of a run): off for the table, whose cells need only the final numbers
curve: false
prepare_data: true  # generate missing datasets first, one task at a time (else the first run of a task does)
# overrides passed to every run; quote them for hydra's grammar, e.g.
#   'extra=["data.root=/scratch/datasets","eval.plots=false"]'
extra: []

hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false
