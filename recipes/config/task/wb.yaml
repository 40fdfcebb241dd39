# Wall, big actions (paper WB): norms N(2, 0.8) clipped to [0.4, 3.6], 64-step episodes
name: wb
env: wall
preset: wb
in_channels: 2
proprio_dim: 0
episode_length: 64
planner_preset: wall_wb
vcreg_over: batch
data_length: 64  # actions per trajectory (65 frames)
eval_episodes: 200  # the paper's evaluation instances
replan_every: 1  # the paper's (replan every step)
cpu_replan_every: 2
