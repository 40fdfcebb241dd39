"""The Python examples of README.md and docs/*.md run as written."""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
BLOCKS = [
    (f"{page.relative_to(ROOT)}[python block {i}]", block)
    for page in PAGES
    for i, block in enumerate(re.findall(r"```python\n(.*?)```", page.read_text(), re.S))
]


def test_readme_has_examples():
    assert sum(name.startswith("README.md") for name, _ in BLOCKS) >= 1
    assert len(BLOCKS) >= 3


def test_readme_stays_short():
    """The README is for users (issue #40: at most 450 lines); reference goes under docs/."""
    lines = len((ROOT / "README.md").read_text().splitlines())
    assert lines <= 450, f"README.md has {lines} lines; move reference material to docs/"


def test_every_relative_link_resolves():
    for page in [*PAGES, *(ROOT / "results").glob("*.md")]:
        for target in re.findall(r"\]\(([^)#:]+)(?:#[^)]*)?\)", page.read_text()):
            assert (page.parent / target).exists(), f"{page.name} links to a missing {target}"


@pytest.mark.parametrize("index", range(len(BLOCKS)), ids=[name for name, _ in BLOCKS])
def test_readme_example_runs(index, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    name, block = BLOCKS[index]
    exec(compile(block, name, "exec"), {"__name__": "__readme__"})
