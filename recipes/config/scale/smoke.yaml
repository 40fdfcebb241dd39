# @package _global_
# Seconds: tiny data, tiny model, a few steps, 2 evaluation episodes (tests).
scale_name: smoke
task:
  episode_length: 24
data:
  num_trajectories: 16
model:
  encoder: tiny
  latent_dim: 64
  predictor_hidden: [64]
train:
  steps: 4
  predictor_steps: null
  batch_size: 4
  optim:
    warmup_steps: 1
  checkpoint_every: 2
eval:
  episodes: 2
  replan_every: 8
  value_pairs: 64
  prediction_problems: 2
planner:
  num_samples: 16
  horizon: 8
  iterations: 1
