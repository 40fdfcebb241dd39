"""Write the lock file: every installed distribution of this venv pinned, the project left out.

Run by ``make lock`` in a fresh venv that resolved pyproject's ranges. Local version labels are
dropped (``torch==2.13.0``, not ``2.13.0+cpu``) so that the lock accepts a CPU or a CUDA build.
"""

import platform
import sys
from datetime import date
from importlib.metadata import distributions

PROJECT = "torchrl-jepa"


def main(path: str) -> None:
    pins = {}
    for dist in distributions():
        name = dist.metadata["Name"]
        if name and name.lower().replace("_", "-") != PROJECT:
            pins[name.lower()] = f"{name}=={dist.version.split('+')[0]}"
    header = [
        "# Every package of a known-good install, pinned: `make setup` and CI install with `-c` this file.",
        "# Regenerate with `make lock` (a fresh venv resolving pyproject.toml's ranges), then `make test`.",
        f"# Generated {date.today()} on Python {platform.python_version()} ({sys.platform}).",
    ]
    lines = header + [pins[k] for k in sorted(pins) if k not in ("pip", "setuptools", "wheel")]
    with open(path, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {path}: {len(lines) - len(header)} pins")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "requirements.lock")
