# @package _global_
# The paper's settings: big encoder (2.2 M) + MLP predictor (1.3 M), Adam lr 0.0028 + cosine,
# 16-step segments, the MPPI presets (2000 samples, horizon 96 WS / 64 WB, replan every step),
# 200 Wall / 80 Maze evaluation instances. The paper does not state its number of gradient steps; 7500
# (10 epochs of all sliding windows of 1000 x 64 trajectories at batch 64) is our choice.
# Hours on a CPU; meant for a GPU.
scale_name: paper
data:
  num_trajectories: 1000
model:
  encoder: big
train:
  steps: 7500
  predictor_steps: 7500
  batch_size: 64
  loss:
    value:
      num_random_goals: 16
eval:
  episodes: ${task_eval:episodes}  # the task's: the paper's protocol (200 Wall, 80 Maze)
  replan_every: ${task_eval:replan_every}  # the task's: the paper's (1 Wall, 4 Maze)
planner:
  num_samples: null
  horizon: null
  iterations: 1
