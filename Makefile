# Two commands do everything on a fresh machine with only Python:
#   make demo   set up .venv, then run the main recipe
#   make test   set up .venv, then run the test suite
# Set-up installs the locked versions of requirements.lock (every transitive package pinned, so
# that a release upstream never changes what `make test` and CI run) and is idempotent: it
# reruns only when pyproject.toml or the lock changes.
#   make lock          regenerate requirements.lock from a fresh resolution of pyproject's ranges
#   make test-latest   a fresh venv with the newest releases pyproject allows, then the fast tests
#   make test-oldest   a fresh venv with pyproject's lower bounds, then the fast tests
# (both keep torch at TORCH_SPEC's CPU build: a newer torch from PyPI is a CUDA build of GBs)

PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch, installed before the project so that pip never pulls a CUDA build.
# (On the reference machine torch==2.13.0 is a CPU wheel on disk; elsewhere use e.g.
#  TORCH_SPEC="torch==2.13.0 --index-url https://download.pytorch.org/whl/cpu".)
TORCH_SPEC ?= torch==2.13.0
LOCK ?= requirements.lock
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
# the project's extras every venv here installs: the tests, the Maze task, the recipes' stack
# (the library alone is `pip install torchrl-jepa`; see pyproject.toml)
EXTRAS ?= test,maze,recipes
# the fast tests: what test-latest and test-oldest run in their venvs
FAST_TESTS ?= -m "not slow"
export MUJOCO_GL ?= egl
export WANDB_MODE ?= offline

.PHONY: demo test setup lint clean lock test-latest test-oldest

setup: $(STAMP)

$(STAMP): pyproject.toml $(LOCK)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install --quiet $(TORCH_SPEC)
	$(PY) -m pip install --quiet -c $(LOCK) -e ".[$(EXTRAS)]"
	@touch $(STAMP)

demo: $(STAMP)
	$(PY) recipes/offline_vf_jepa.py

# the suite on every core: one pytest shard of whole files per core (tests/parallel.py)
test: $(STAMP)
	$(PY) tests/parallel.py

# ruff, then the package's layers (import-linter's contracts in pyproject.toml)
lint: $(STAMP)
	$(VENV)/bin/ruff check . && $(VENV)/bin/ruff format --check .
	$(VENV)/bin/lint-imports --no-cache

# A fresh venv of the newest allowed releases; its `pip freeze` (less the project) is the lock.
lock:
	rm -rf .venv-lock
	$(PYTHON) -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet $(TORCH_SPEC)
	.venv-lock/bin/python -m pip install --quiet ".[$(EXTRAS)]"
	.venv-lock/bin/python .ci/write_lock.py $(LOCK)
	rm -rf .venv-lock

test-latest:
	rm -rf .venv-latest
	$(PYTHON) -m venv .venv-latest
	.venv-latest/bin/python -m pip install --quiet $(TORCH_SPEC)
	.venv-latest/bin/python -c "import torch; print('torch==' + torch.__version__.split('+')[0])" > .venv-latest/torch.txt
	.venv-latest/bin/python -m pip install --quiet --upgrade --upgrade-strategy eager -c .venv-latest/torch.txt -e ".[$(EXTRAS)]"
	.venv-latest/bin/python .ci/versions.py
	.venv-latest/bin/python -m pytest $(FAST_TESTS)

test-oldest:
	rm -rf .venv-oldest
	$(PYTHON) -m venv .venv-oldest
	.venv-oldest/bin/python -m pip install --quiet $(TORCH_SPEC)
	$(PYTHON) .ci/lower_bounds.py --torch "$$(.venv-oldest/bin/python -c "import torch; print(torch.__version__)")" > .venv-oldest/lower-bounds.txt
	.venv-oldest/bin/python -m pip install --quiet -c .venv-oldest/lower-bounds.txt -e ".[$(EXTRAS)]"
	.venv-oldest/bin/python .ci/versions.py
	.venv-oldest/bin/python -m pytest $(FAST_TESTS)

clean:
	rm -rf $(VENV) .venv-lock .venv-latest .venv-oldest outputs multirun .pytest_cache
