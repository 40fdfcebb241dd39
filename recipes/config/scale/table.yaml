# @package _global_
# Table 2's budget at CPU scale: scale=default's data, encoder, windows, planner and E = 300
# encoder-updating steps, with P = 3000 predictor updates for every approach (Sep: 300 encoder
# steps, then 3000 predictor steps on the frozen encoder's cached latents; joint: 300 joint
# steps, then 2700 predictor steps on the frozen encoder). P comes from the predictor-steps
# curve of VF and VF_quasi on WB (README, "Table budget"): success flattens from P = 900-1500,
# the 16-step prediction error keeps halving to P = 3000; predictor steps cost ~0.12 s each.
defaults:
  - default
  - _self_

scale_name: table
train:
  predictor_steps: 3000
