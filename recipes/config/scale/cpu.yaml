# @package _global_
# What this 2-core machine can run for the table: full data, the paper's model (big encoder,
# 2.2 M params), the paper's WB horizon with K = 500 (paper 2000) and replanning every 2 (paper 1).
# Training length from the measured curve (README "Results", VF_quasi WB): the value quality
# saturates by 1000 encoder steps (Spearman 0.22 / 0.37 / 0.53 / 0.56 at 100 / 250 / 500 / 1000)
# and success is flat within noise beyond 250 predictor steps (0.06 / 0.32 / 0.22 over 50
# episodes at 100 / 250 / 500, 0.36 over 200 at 1000).
scale_name: cpu
data:
  num_trajectories: 1000
model:
  encoder: big
train:
  steps: 1000
  predictor_steps: 1000
  batch_size: 64
  loss:
    value:
      num_random_goals: 4
  compile: true  # 1.15x per VF_quasi encoder step for ~40 s of compiling (bench_trainer_phases.py)
eval:
  episodes: ${task_eval:episodes}  # the task's at this scale: the paper's (200 Wall, 80 Maze)
  curve_steps: [100, 250, 500, 1000]
  curve_episodes: 50
  replan_every: ${task_eval:replan_every}  # the task's at this scale: 2 Wall (paper 1), 4 Maze
planner:
  num_samples: 500
  horizon: null  # the task preset's (WB 64, WS 96)
  iterations: 1
