#!/usr/bin/env bash
# Wheels of the dependencies that the device tool's GPU image lacks, so that gpu_check.sh runs
# there with no network. The image (Python 3.12, x86-64) has torch (CUDA), numpy, matplotlib,
# tqdm, pyyaml, scipy, pytest, jinja2, imageio and cloudpickle; it lacks torchrl, tensordict,
# hydra, gymnasium and mujoco. The versions are those of the local environment (what the CPU
# suite passed with).
#
#   bash benchmarks/gpu_bundle.sh            # writes .whl/ (git-ignored, ~26 MB)
#   then, with the device tool: carry [".whl"], command "bash benchmarks/gpu_check.sh"
#
# --maze adds gymnasium-robotics and pettingzoo (+27 MB; only the Maze task needs them).
# GPU_PYTHON_VERSION (default 3.12) picks another interpreter; tests/test_gpu_bundle.py builds a
# bundle for the local one and runs the device tests from it in a bare environment.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-.venv/bin/python}
DEST=${DEST:-.whl}
PYVER=${GPU_PYTHON_VERSION:-3.12}
MAZE=0
for arg in "$@"; do
    case $arg in
        --maze) MAZE=1 ;;
        *) echo "unknown argument: $arg (expected --maze)" >&2; exit 2 ;;
    esac
done

packages=(torchrl tensordict hoptorch pyvers hydra-core omegaconf gymnasium farama-notifications
          mujoco mujoco-core glfw pyopengl)
[[ $MAZE == 1 ]] && packages+=(gymnasium-robotics pettingzoo)

version() {  # the installed version of a distribution, or fail naming it
    "$PY" -c "import importlib.metadata as m, sys; print(m.version(sys.argv[1]))" "$1" 2>/dev/null \
        || { echo "gpu_bundle: $1 is not installed in $PY's environment (run make setup)" >&2; exit 1; }
}

platforms=()
for tag in manylinux_2_{17,24,27,28,31,34,35}_x86_64 manylinux2014_x86_64 manylinux1_x86_64; do
    platforms+=(--platform "$tag")
done

rm -rf "$DEST.tmp" && mkdir -p "$DEST.tmp"
for name in "${packages[@]}"; do
    "$PY" -m pip download --quiet --no-deps --only-binary=:all: --python-version "$PYVER" \
        --implementation cp "${platforms[@]}" -d "$DEST.tmp" "$name==$(version "$name")"
done
# antlr4-python3-runtime (hydra's parser) is published as a source archive only: build its
# pure-Python wheel here.
"$PY" -m pip wheel --quiet --no-deps --no-build-isolation -w "$DEST.tmp" \
    "antlr4-python3-runtime==$(version antlr4-python3-runtime)"
rm -rf "$DEST" && mv "$DEST.tmp" "$DEST"
echo "gpu_bundle: $(ls "$DEST" | wc -l) wheels, $(du -sh "$DEST" | cut -f1) in $DEST for Python $PYVER"
