# Two commands do everything on a fresh machine with only Python:
#   make demo   set up .venv, then run the main recipe
#   make test   set up .venv, then run the test suite
# Set-up is idempotent: it reruns only when pyproject.toml changes.

PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch, installed before the project so that pip never pulls a CUDA build.
# (On the reference machine torch==2.13.0 is a CPU wheel on disk; elsewhere use e.g.
#  TORCH_SPEC="torch --index-url https://download.pytorch.org/whl/cpu".)
TORCH_SPEC ?= torch==2.13.0
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl
export WANDB_MODE ?= offline

.PHONY: demo test setup lint clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -e ".[test]"
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) recipes/offline_vf_jepa.py

test: $(STAMP)
	$(PY) -m pytest

lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .

clean:
	rm -rf $(VENV) outputs multirun .pytest_cache
