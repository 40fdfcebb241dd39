"""Every main-recipe command of README.md and docs/*.md composes and validates as written: its
groups and keys exist, no key of an older release, every value in range (what the recipe checks
before any work). The runs themselves are tested elsewhere (smoke scale)."""

import re
import shlex
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_jepa.experiment import load_config
from torchrl_jepa.experiment.cli import refuse_renamed_keys
from torchrl_jepa.experiment.resolvers import register_config_resolvers

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _commands() -> list[tuple[str, list[str]]]:
    found = []
    for page in PAGES:
        for block in re.findall(r"```bash\n(.*?)```", page.read_text(), re.S):
            for line in block.replace("\\\n", " ").splitlines():
                line = line.split("  #")[0].strip()
                if line.startswith("python recipes/offline_vf_jepa.py"):
                    found.append((f"{page.name}: {line}", shlex.split(line)[2:]))
    return found


COMMANDS = _commands()


def test_the_pages_document_recipe_commands():
    assert len(COMMANDS) >= 5


@pytest.mark.parametrize("overrides", [c for _, c in COMMANDS], ids=[n for n, _ in COMMANDS])
def test_a_documented_recipe_command_composes_and_validates(overrides):
    overrides = [o for o in overrides if not o.startswith("--")]  # --cfg job and the like
    if not torch.cuda.is_available():  # a GPU command: the rest of it is still checked here
        overrides = ["device=cpu" if o.startswith("device=cuda") else o for o in overrides]
    refuse_renamed_keys(overrides)  # exits (SystemExit) on a key of an older release
    register_config_resolvers()
    with initialize_config_dir(config_dir=str(ROOT / "recipes" / "config"), version_base="1.3"):
        cfg = compose(config_name="offline_vf_jepa", overrides=overrides)
    load_config(cfg)  # every group built and validated, as the recipe does before any work
