# Wall, small actions (paper WS): norms N(1, 0.4) clipped to [0.2, 1.8], 200-step episodes
name: ws
env: wall
preset: ws
in_channels: 2
proprio_dim: 0
episode_length: 200
planner_preset: wall_ws
vcreg_over: batch
data_length: 64  # actions per trajectory (65 frames)
eval_episodes: 200  # the paper's evaluation instances
replan_every: 1  # the paper's (replan every step)
cpu_replan_every: 2
