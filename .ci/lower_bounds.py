"""Print pip constraints pinning every dependency of pyproject.toml at its lower bound.

``make test-oldest`` installs the project with them. torch is pinned at the version already
installed (``--torch VERSION``: the CPU wheel; pip would otherwise fetch a CUDA build). Runs on
any Python >= 3.11 with the standard library only.
"""

import argparse
import re
import sys
import tomllib
from pathlib import Path

NAME = re.compile(r"^\s*([A-Za-z0-9][A-Za-z0-9._-]*)")
LOWER = re.compile(r">=\s*([0-9][^,;\s]*)")


def lower_bounds(pyproject: Path) -> dict[str, str]:
    """``{name: lower bound}`` of the dependencies and optional dependencies that have one."""
    project = tomllib.loads(pyproject.read_text())["project"]
    specs = list(project["dependencies"])
    for extra in project.get("optional-dependencies", {}).values():
        specs += extra
    bounds = {}
    for spec in specs:
        name, low = NAME.match(spec), LOWER.search(spec.split(";")[0])
        if name and low:
            bounds[name.group(1).lower()] = low.group(1)
    return bounds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--torch", required=True, help="the installed torch version")
    installed = parser.parse_args().torch.split("+")[0]
    bounds = lower_bounds(Path(__file__).resolve().parents[1] / "pyproject.toml")
    torch_lower = bounds.pop("torch", None)
    print(f"# lower bounds of pyproject.toml; torch kept at the installed {installed}")
    print(
        f"lower bounds; torch {installed} installed (pyproject: >= {torch_lower})", file=sys.stderr
    )
    print(f"torch=={installed}")
    for name, low in sorted(bounds.items()):
        print(f"{name}=={low}")


if __name__ == "__main__":
    main()
