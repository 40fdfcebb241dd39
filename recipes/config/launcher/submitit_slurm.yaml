# hydra-submitit-launcher on SLURM: each multirun becomes one job array, one run per task.
#   python recipes/reproduce_table.py launcher=submitit_slurm launcher.params.partition=cpu \
#       launcher.params.timeout_min=600 'extra=[data.root=/shared/datasets]'
# The datasets are generated on the submitting node first (prepare_data=true): point data.root at
# storage the compute nodes share (as `outputs`). Each run uses its job's GPU when it has one
# (device=auto): for scale=paper on GPU nodes use launcher=submitit_slurm_gpu (one GPU per
# run); without GPUs a run at scale=cpu takes hours on 2 cores, so give it time or cores.
# A run killed at its time limit is requeued up to max_num_timeout times and resumes from its
# checkpoints/last.pt (on any device: checkpoints load with map_location).
name: submitit_slurm
plugin: submitit_slurm
threads: ${.params.cpus_per_task}  # train.threads of each run
params:  # hydra.launcher.<key>=<value>; null keeps the plugin's default
  partition: null  # your cluster's partition
  account: null
  qos: null
  timeout_min: 480  # per run
  cpus_per_task: 4
  gpus_per_node: null  # submitit_slurm_gpu sets 1 (the runs' device=auto then picks cuda)
  mem_gb: 16
  array_parallelism: 64  # runs at a time
  max_num_timeout: 3  # requeues after a timeout (the recipe resumes)
  setup: null  # shell lines run before the job, e.g. ["source .venv/bin/activate"]
