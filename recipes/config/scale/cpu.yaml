# @package _global_
# What this 2-core machine can run for the table: full data, the paper's model (big encoder,
# 2.2 M params), a reduced planning budget. The training length is NOT yet chosen by a measured
# saturation curve (open item, see README "Results").
scale_name: cpu
data:
  num_trajectories: 1000
model:
  encoder: big
train:
  steps: 1000
  predictor_steps: 1000
  batch_size: 64
  num_random_goals: 4
eval:
  episodes: ${task.eval_episodes}  # the paper's: 200 Wall, 80 Maze
  curve_steps: [100, 250, 500, 1000]
  curve_episodes: 50
  replan_every: ${task.cpu_replan_every}  # 2 Wall (paper: 1), 4 Maze (paper: 4)
planner:
  num_samples: 500
  horizon: null  # the task preset's (WB 64, WS 96)
  iterations: 1
