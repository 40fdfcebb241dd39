"""The library stands alone: ``import torchrl_jepa`` loads none of the harness's stack (hydra,
omegaconf, wandb, submitit, matplotlib) nor the Maze extra (gymnasium-robotics, MuJoCo); the
parts that need an optional package name the extra that brings it."""

import json
import subprocess
import sys

import pytest

OPTIONAL = {"hydra", "omegaconf", "gymnasium_robotics", "wandb", "matplotlib", "submitit", "mujoco"}


def _loaded(statement: str) -> set[str]:
    """The top-level packages of :data:`OPTIONAL` that ``statement`` loads in a fresh
    interpreter."""
    code = (
        f"import sys; {statement}; import json;"
        f" print(json.dumps(sorted({{m.split('.')[0] for m in sys.modules}} & set({sorted(OPTIONAL)!r}))))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    return set(json.loads(out.stdout.strip().splitlines()[-1]))


def test_import_loads_no_optional_package_beyond_torchrl_s_own():
    # `import torchrl.envs` alone loads MuJoCo where it is installed (torchrl's own
    # `@implement_for("mujoco")` in torchrl/envs/custom/mujoco/microduck.py), and the library
    # needs torchrl.envs: MuJoCo is compared against what torchrl's import loads, not against
    # nothing.
    baseline = _loaded("import torchrl.envs")
    assert _loaded("import torchrl_jepa") - baseline == set()


def test_the_tasks_and_their_registry_load_no_optional_package():
    baseline = _loaded("import torchrl.envs")
    statement = "import torchrl_jepa.tasks as t; [t.get_task(n) for n in sorted(t.TASKS)]"
    assert _loaded(statement) - baseline == set()


def test_a_missing_maze_extra_is_named(monkeypatch):
    """Without MuJoCo, building a Maze env says which extra brings it."""
    for name in [m for m in sys.modules if m.startswith("torchrl_jepa.tasks.maze.env")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "mujoco", None)  # `import mujoco` raises ImportError
    with pytest.raises(
        ImportError, match=r"needs the maze extra .* pip install torchrl-jepa\[maze\]"
    ):
        import torchrl_jepa.tasks.maze.env  # noqa: F401


def test_a_missing_plotting_stack_is_named(monkeypatch):
    for name in [m for m in sys.modules if m.startswith("torchrl_jepa.tasks.plots")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(ImportError, match=r"recipes extra: pip install torchrl-jepa\[recipes\]"):
        import torchrl_jepa.tasks.plots  # noqa: F401
