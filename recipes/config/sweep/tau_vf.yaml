# @package _global_
# Appendix "Hyperparameter optimization", right curve for VF: success against tau (expectile)
# with the paper's gamma = 0.98, WS dataset of data.seed=7.
#   python recipes/offline_vf_jepa.py -m +sweep=tau_vf
defaults:
  - override /task: ws
  - override /approach: VF

data:
  seed: 7
train:
  loss:
    value:
      gamma: 0.98
run_dir: outputs/sweeps/${approach.name}/gamma${train.loss.value.gamma}-tau${train.loss.value.expectile}-${scale_name}-seed${seed}

hydra:
  sweeper:
    params:
      train.loss.value.expectile: 0.5,0.6,0.7,0.8,0.9,0.95
