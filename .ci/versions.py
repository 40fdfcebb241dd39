"""Print the versions of the packages that matter, as resolved in this venv."""

import platform
from importlib.metadata import PackageNotFoundError, version

PACKAGES = [
    "torch",
    "torchrl",
    "tensordict",
    "numpy",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "PyOpenGL",
    "hydra-core",
    "wandb",
    "matplotlib",
    "scipy",
    "pytest",
]

if __name__ == "__main__":
    found = []
    for name in PACKAGES:
        try:
            found.append(f"{name}=={version(name)}")
        except PackageNotFoundError:
            found.append(f"{name}: not installed")
    print(f"Python {platform.python_version()}: " + ", ".join(found))
