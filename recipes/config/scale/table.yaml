# @package _global_
# Table 2's budget at CPU scale: scale=default's data, encoder, windows, planner and E = 300
# encoder-updating steps, with P = 3000 predictor updates for every approach (Sep: 300 encoder
# steps, then 3000 predictor steps on the frozen encoder's cached latents; joint: 300 joint
# steps, then 2700 predictor steps on the frozen encoder). P comes from the predictor-steps
# curve of VF and VF_quasi on WB (README, "Table budget"): success flattens from P = 900-1500,
# the 16-step prediction error keeps halving to P = 3000; predictor steps cost ~0.12 s each.
# The value loss's γ / τ per distance: the appendix's procedure run at this budget (WS data of
# data.seed=7, 2-3 seeds at the best points; results/tau_gamma.md, "selected"). They apply to the
# VF family (Euclidean: VF, VF_pred, VF_VCReg, VF_VCReg_pred; IQE: VF_quasi, VF_quasi_pred);
# train.loss.value.gamma / .expectile override them (the paper's: Euclidean 0.98 / 0.8, IQE 0.93 / 0.6).
# fp32 throughout (bf16 off, not `auto`): the cells are run on whatever CPU a session gets
# (AMX, AVX-512 bf16, AVX2 only) and `auto` would train some in bf16 and others in fp32.
defaults:
  - default
  - _self_

scale_name: table
train:
  bf16: false
  predictor_steps: 3000
  loss:
    value:
      per_distance:
        euclidean: {gamma: 0.99, expectile: 0.8}
        iqe: {gamma: 0.98, expectile: 0.8}
planner:
  bf16: false
