# submitit_slurm with one GPU per run: each run's device=auto picks its job's GPU (scale=paper).
#   python recipes/reproduce_table.py launcher=submitit_slurm_gpu launcher.params.partition=gpu scale=paper
defaults:
  - submitit_slurm
  - _self_
name: submitit_slurm_gpu
params:
  gpus_per_node: 1
  cpus_per_task: 8  # data windows, MuJoCo rendering (Maze) and the CPU side of each step
  timeout_min: 240
