# Main recipe: train a (value-guided) JEPA world model on offline Wall data, then plan with MPPI.
#   python recipes/offline_vf_jepa.py task=wb approach=VF seed=3 train.steps=2000
defaults:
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

data:
  root: datasets  # cached datasets (relative to the launch directory)
  seed: 0  # training data seed; evaluation uses eval.seed, disjoint
  num_trajectories: 1000
  length: ${task_attr:data_length}  # actions per trajectory
  workers: 2  # Maze rendering processes

model:
  encoder: small  # big (2.2 M, the paper's) | small (365 k) | tiny (tests)
  latent_dim: 512
  predictor_hidden: [1024, 512]
  predictor_residual: true  # z_{t+1} = z_t + MLP(z_t, a_t): 1-step error 0.0023 vs 1.43 (see README)
  iqe_dim_per_component: 8
  latent_map_hidden: 1024  # two_level: h = Linear(D, 1024) -> GELU -> Linear(1024, D)

train:  # maps 1:1 onto torchrl_jepa.training.TrainConfig (tests/recipes check it)
  steps: 1000  # per phase (Sep: encoder phase, then predictor_steps predictor steps)
  predictor_steps: null  # null: same as steps
  batch_size: 64  # windows per step
  slice_len: 17  # frames per window (16 transitions, the paper's segments)
  # cosine: peak lr, warmup_steps, cosine to min_lr_fraction, weight_decay, grad_clip (ours);
  # pldm: PLDM's optimiser, lr read as its base_lr (peak lr * batch / 256, 10 % warm-up, decay to
  # 1e-3 of the peak, weight decay 1e-6, no clipping; the other four keys are ignored)
  schedule: cosine
  lr: 0.0028
  warmup_steps: 50
  min_lr_fraction: 0.0
  weight_decay: 0.0
  grad_clip: 1.0
  bf16: auto  # true | false | auto: where it beats fp32 (AMX / AVX-512 BF16 CPUs, bf16 GPUs; not AVX2-only CPUs)
  gamma: null  # null: the paper's (0.98 Euclidean, 0.93 IQE)
  expectile: null  # null: the paper's (0.80 Euclidean, 0.60 IQE)
  # per-distance γ/τ used where gamma/expectile are null, e.g. {iqe: {gamma: 0.98, expectile: 0.8}}
  # (null, or a distance left out: the paper's); scale=table sets the appendix sweep's choice
  value_defaults: null
  num_random_goals: 16
  # goals of L_VF: batch (the paper's: each window's last frame + num_random_goals batch frames)
  # | trajectory (also one goal per state from its own trajectory: p_trajgoal geometric offsets
  # of parameter 1 - gamma, p_futuregoal uniform later frames, the rest random dataset frames)
  goals: batch
  p_trajgoal: 0.625
  p_futuregoal: 0.0
  value_target_tau: 1.0  # 1.0: V_bar is a plain stop-gradient (the paper); HILP uses an EMA, 0.005
  prediction_target_tau: 0.01
  vcreg_std_coeff: null  # null: VCRegLoss's defaults (PLDM's Wall values)
  vcreg_cov_coeff: null
  vcreg_over: ${task_attr:vcreg_over}  # batch (Wall) | batch_time (Maze)
  # PLDM's extra terms (0: off; PLDM's Wall values 0.24535, 0.74242, 1.072): VCReg's std over
  # time and temporal smoothness, and an inverse-dynamics head (fixed, random, as PLDM's)
  vcreg_std_t_coeff: 0.0
  vcreg_sim_t_coeff: 0.0
  idm_coeff: 0.0
  idm_action_scale: ${task_attr:action_bound}  # IDM targets are a_t / this
  contrastive_temperature: 1.0
  teacher_forcing: false
  checkpoint_every: 100
  threads: 2
  compile: false  # torch.compile the encoder's training forward (~40 s once; worth it from ~500 big-encoder steps)

planner:
  name: mppi  # mppi | cem (elites: 10 % of num_samples; use iterations >= 3)
  preset: ${task_attr:planner_preset}
  num_samples: null  # null: the preset's value
  horizon: null
  iterations: null
  bf16: auto  # true | false | auto: where it beats fp32 (AMX / AVX-512 BF16 CPUs, bf16 GPUs; not AVX2-only CPUs)

eval:
  seed: 1000003  # evaluation problems; disjoint from data.seed by construction
  episodes: 50
  replan_every: 1
  chunk: 50  # episodes planned per call
  value_pairs: 2000
  probe_frames: 3000  # training frames of the linear probes (latent -> position, Wall layout)
  plots: true
  # Training-length curve: evaluate at these steps of each phase (value quality always, MPC
  # success with curve_episodes episodes once the predictor trains); [] for none.
  curve_steps: []
  curve_episodes: 50

hydra:
  run:
    dir: ${run_dir}
  job:
    chdir: false
  # hydra writes nothing into the run directory: a refused run leaves it as it was, and the
  # run's settings are its config.full.json (written once the directory accepts the run)
  output_subdir: null
