# Wall, big actions (paper WB): norms N(2, 0.8) clipped to [0.4, 3.6], 64-step episodes
name: wb
env: wall
preset: wb
in_channels: 2
proprio_dim: 0
episode_length: 64
planner_preset: wall_wb
vcreg_over: batch
