#!/usr/bin/env bash
# The GPU checks of the device issue as one script, for one call of the device tool:
#
#   bash benchmarks/gpu_bundle.sh                       # here, once: the wheels the GPU image lacks
#   run(carry=[".whl"], timeout_s=600, command="bash benchmarks/gpu_check.sh")
#
# Elsewhere (a CUDA build of torch with the package installed) plain `bash benchmarks/gpu_check.sh`.
# Steps, in order of what they tell: the device tests (tests/test_device.py, CUDA-marked ones
# included), the cost of a scale=paper run from measured unit times (paper_cost_floor.py), a short
# scale=paper WB run of the recipe projected to a full one (project_paper_cost.py), then the
# precision, planner-chunk and trainer benchmarks (side-by-side ratios). Each step has a time
# limit, and all of them a deadline (GPU_CHECK_SECONDS, 540 by default) so that the summary is
# printed before the tool's 600 s limit. Writes $OUT/gpu_check.log (everything) and
# $OUT/paper_probe_metrics.json. About 6-8 minutes on an H100 (not yet measured).
#
# GPU_CHECK_SMOKE=1 runs the same steps at toy sizes on the CPU: a check of the script and of the
# bundle (e.g. in a bare venv with only the GPU image's packages, PYTHONPATH set by this script).
set -uo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=egl WANDB_MODE=offline PYTHONUNBUFFERED=1
OUT=${OUT:-outputs/gpu-check}
mkdir -p "$OUT"
LOG="$OUT/gpu_check.log"
: >"$LOG"
PY=${PYTHON:-python3}
DEADLINE=$((SECONDS + ${GPU_CHECK_SECONDS:-540}))

if [[ -d .whl ]]; then  # the GPU image has torch but not torchrl, tensordict, hydra, gymnasium, mujoco
    site=${GPU_SITE:-/tmp/gpu-site}
    if ! "$PY" -m pip install --quiet --no-index --no-deps --no-compile --no-cache-dir --upgrade \
        --target "$site" .whl/*.whl >>"$LOG" 2>&1; then
        echo "gpu_check: installing the wheels of .whl failed:" >&2
        tail -n 20 "$LOG" >&2
        exit 1
    fi
    export PYTHONPATH="$site${PYTHONPATH:+:$PYTHONPATH}"
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"

if [[ ${GPU_CHECK_SMOKE:-0} == 1 ]]; then
    DEV=cpu
    TESTS=(-m "not gpu")
    FLOOR=(--device cpu --repeats 1)
    PROBE=(scale=smoke eval.episodes=2)
    PRECISION=(--encoder small --frames 64 --repeats 1)
    PLANNER=(--settings small --methods ours raw --chunk-size 1024 4096 --reps 1)
    TRAINER=(--encoder small --steps 1 --trajectories 32)
else
    DEV=cuda
    TESTS=()
    FLOOR=(--device cuda --repeats 3)
    PROBE=(scale=paper train.steps=200 train.predictor_steps=200 eval.episodes=50)
    PRECISION=(--encoder big --frames 1088 --repeats 5)
    PLANNER=(--settings wb wb:50 --methods ours raw --chunk-size 4096 131072 --reps 3)
    TRAINER=(--encoder big --steps 10)
fi

SUMMARY=()
FAILED=0
step() {  # step NAME LIMIT_SECONDS COMMAND...: run it, logged, within its limit and the deadline
    local name=$1 limit=$2 left=$((DEADLINE - SECONDS)) start=$SECONDS rc
    shift 2
    if ((left < 15)); then
        SUMMARY+=("$(printf '%-12s skipped: %ss left before the deadline' "$name" "$left")")
        FAILED=1
        return
    fi
    ((limit > left)) && limit=$left
    echo "=== $name (limit ${limit} s): $*" | tee -a "$LOG"
    timeout "$limit" "$@" 2>&1 | tee -a "$LOG"
    rc=${PIPESTATUS[0]}
    ((rc != 0)) && FAILED=1
    SUMMARY+=("$(printf '%-12s rc %-3s %4s s' "$name" "$rc" $((SECONDS - start)))")
}

step env 60 "$PY" -c "
import torch, torchrl, tensordict
print('torch', torch.__version__, 'cuda', torch.version.cuda, 'torchrl', torchrl.__version__,
      'tensordict', tensordict.__version__)
print(torch.cuda.get_device_name(0) if torch.cuda.is_available() else 'no CUDA device')"
[[ $DEV == cuda ]] && command -v nvidia-smi >/dev/null && nvidia-smi -L | tee -a "$LOG"
step tests 150 "$PY" -m pytest -q -p no:cacheprovider "${TESTS[@]}" tests/test_device.py
step cost-floor 120 "$PY" benchmarks/paper_cost_floor.py "${FLOOR[@]}"
rm -rf outputs/paper-probe
step probe 210 "$PY" recipes/offline_vf_jepa.py "${PROBE[@]}" "device=$DEV" eval.plots=false \
    logger=csv run_dir=outputs/paper-probe
if [[ -f outputs/paper-probe/metrics.json ]]; then
    cp outputs/paper-probe/metrics.json "$OUT/paper_probe_metrics.json"
    step projection 30 "$PY" benchmarks/project_paper_cost.py outputs/paper-probe
fi
step precision 60 "$PY" benchmarks/bench_precision.py --device "$DEV" "${PRECISION[@]}"
step planner 90 "$PY" benchmarks/bench_planner.py --device "$DEV" "${PLANNER[@]}"
step trainer 120 "$PY" benchmarks/bench_trainer_phases.py --device "$DEV" "${TRAINER[@]}"

{
    echo "=== summary ($SECONDS s in all)"
    printf '%s\n' "${SUMMARY[@]}"
} | tee -a "$LOG"
exit "$FAILED"
