# @package _global_
# The bare command (make demo): about 7 minutes on a 2-core CPU (measured, see README).
scale_name: default
data:
  num_trajectories: 1000
model:
  encoder: small
train:
  steps: 300
  predictor_steps: 300
  batch_size: 64
  loss:
    value:
      num_random_goals: 4
eval:
  episodes: 50
  replan_every: 4
planner:
  num_samples: 200
  horizon: 32
  iterations: 1
