# @package _global_
# The bare command (make demo): <= 10 minutes on a 2-core CPU. Placeholder values, being measured.
scale_name: default
data:
  num_trajectories: 1000
model:
  encoder: small
train:
  steps: 600
  predictor_steps: 300
  batch_size: 64
eval:
  episodes: 50
  replan_every: 1
planner:
  num_samples: 200
  horizon: 32
  iterations: 1
