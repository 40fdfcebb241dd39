# Main recipe: train a (value-guided) JEPA world model on offline Wall data, then plan with MPPI.
#   python recipes/offline_vf_jepa.py task=wb approach=VF seed=3 train.steps=2000
#
# Every key of data, model, train, planner and eval has its default and its documentation in its
# dataclass (torchrl_jepa.experiment.config: DataConfig, ModelConfig, PlannerConfig, EvalConfig;
# torchrl_jepa.training: TrainConfig), registered as `recipe_defaults`. This file keeps the
# recipe's choices over them, the run switches and the groups; `python recipes/offline_vf_jepa.py
# --cfg job` prints the whole composed config.
defaults:
  - recipe_defaults
  - _self_
  - task: wb
  - approach: VF_quasi
  - scale: default
  - logger: wandb
  - override hydra/job_logging: stdout  # no log file: the run directory holds the run's files only

seed: 0
device: auto  # auto (CUDA when available, else CPU) | cpu | cuda | cuda:N; data and MuJoCo stay on the CPU
# Re-running the same command resumes in the same run directory (or reports the finished run).
resume: true
force: false  # re-run even if metrics.json says the run is finished
run_dir: outputs/${task_attr:label}/${approach.name}/${scale_name}-seed${seed}

# the task's defaults, written once in torchrl_jepa.tasks
data:
  length: ${task_attr:data_length}  # actions per trajectory
train:
  loss:
    vcreg:
      over: ${task_attr:vcreg_over}  # batch (Wall) | batch_time (Maze)
    idm:
      action_scale: ${task_attr:action_bound}  # IDM targets are a_t / this
  bf16: auto  # true | false | auto: where it beats fp32 (AMX / AVX-512 BF16 CPUs, bf16 GPUs; not AVX2-only CPUs)
planner:  # preset null: the task's; num_samples, horizon, iterations and planner.<name>.* override it
  bf16: auto  # true | false | auto, as train.bf16

hydra:
  run:
    dir: .  # hydra creates no folder: RunDir creates run_dir once the settings are accepted
  job:
    chdir: false
  # hydra writes nothing into the run directory: a refused run leaves it as it was, and the
  # run's settings are its config.full.json (written once the directory accepts the run)
  output_subdir: null
