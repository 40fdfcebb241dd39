#!/usr/bin/env bash
# The GPU checks of the device issue, as one script (a CUDA build of torch and the package
# installed in the active environment). Prints the card, runs the CUDA-marked tests, the two
# benchmarks on the device (side-by-side ratios), and a short scale=paper WB run whose timings
# project a full run and Table 2 (benchmarks/project_paper_cost.py). About 10 minutes on an H100.
set -euo pipefail
export MUJOCO_GL=egl WANDB_MODE=offline
python -c "import torch; assert torch.cuda.is_available(), 'no CUDA device'; print(torch.__version__, torch.cuda.get_device_name(0))"
python -m pytest -q -m gpu tests/test_device.py
python benchmarks/bench_trainer_phases.py --device cuda --encoder big --steps 10
python benchmarks/bench_planner.py --device cuda --settings wb:50 --methods ours stock raw
python recipes/offline_vf_jepa.py scale=paper device=cuda train.steps=300 train.predictor_steps=300 \
    eval.episodes=20 eval.plots=false logger=csv run_dir="${OUT:-outputs}/paper-probe"
python benchmarks/project_paper_cost.py "${OUT:-outputs}/paper-probe"
