# @package _global_
# Appendix "Hyperparameter optimization", left curve: planning success against gamma with
# tau = 0.7, for VF and VF_quasi, on a WS dataset generated with data.seed=7 (not the main data).
#   python recipes/offline_vf_jepa.py -m +sweep=gamma [scale=default] [seed=0,1,2]
#   python recipes/sweep_tau_gamma.py            # runs both sweeps, then draws the figure
defaults:
  - override /task: ws

data:
  seed: 7
train:
  loss:
    value:
      expectile: 0.7
run_dir: outputs/sweeps/${approach.name}/gamma${train.loss.value.gamma}-tau${train.loss.value.expectile}-${scale_name}-seed${seed}

hydra:
  sweeper:
    params:
      approach: VF,VF_quasi
      train.loss.value.gamma: 0.5,0.7,0.8,0.9,0.93,0.95,0.98,0.99
