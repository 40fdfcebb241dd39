# PointMaze (paper "Maze"): gymnasium-robotics + MuJoCo, target-velocity actions (norm <= 5),
# 3x64x64 top-down frames, velocity as an encoder input, 5 training layouts, unseen eval layouts.
name: maze
env: maze
preset: maze
in_channels: 3
proprio_dim: 2  # the ball's velocity
episode_length: 200
planner_preset: maze
vcreg_over: batch_time
data_length: 100  # actions per trajectory (101 frames)
eval_episodes: 80  # the paper's evaluation instances
replan_every: 4  # the paper's
cpu_replan_every: 4
