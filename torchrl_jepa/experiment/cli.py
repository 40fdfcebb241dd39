"""Command-line behaviour shared by the recipes: an expected error (a refused run, a bad
setting, a damaged file, a full disk) is printed as its message alone with exit code 2; the
traceback is for bugs, or shown with ``HYDRA_FULL_ERROR=1``. SIGINT (Ctrl-C) and SIGTERM print one
line saying how to continue and exit with code 130 / 143 (training stops after a checkpoint at
the step it reached: :mod:`torchrl_jepa.interrupt`)."""

from __future__ import annotations

import functools
import os
import sys
from collections.abc import Callable
from typing import Any, TypeVar

from torchrl_jepa.data import DatasetError
from torchrl_jepa.experiment.config import ConfigError
from torchrl_jepa.experiment.run import CheckpointError, RunDirBusy, RunDirConflict
from torchrl_jepa.interrupt import Interrupted, exit_interrupted, handle_signals

EXPECTED_ERRORS = (ConfigError, DatasetError, RunDirConflict, RunDirBusy, CheckpointError, OSError)

F = TypeVar("F", bound=Callable[..., Any])


def _multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def expected_errors_exit(task: F) -> F:
    """Wrap a hydra task function: an :data:`EXPECTED_ERRORS` error prints ``error: MESSAGE``
    on stderr and exits with code 2 (single runs; a multirun's launcher reports its jobs); an
    interruption prints one line and exits with 130 (SIGINT) or 143 (SIGTERM)."""

    @functools.wraps(task)
    def wrapper(*args, **kwargs):
        try:
            with handle_signals():
                return task(*args, **kwargs)
        except Interrupted as err:
            exit_interrupted(err)
        except EXPECTED_ERRORS as err:
            if os.environ.get("HYDRA_FULL_ERROR") == "1" or _multirun():
                raise
            print(f"error: {err}\n(HYDRA_FULL_ERROR=1 shows the traceback)", file=sys.stderr)
            raise SystemExit(2) from None

    return wrapper  # type: ignore[return-value]


def refuse_renamed_keys(argv: list[str]) -> None:
    """Exit with code 2 and a message naming the new key for a command-line override of a
    ``train`` key renamed when the group got its blocks (``train.lr=...``: hydra would only say
    that the key is not in the config)."""
    from torchrl_jepa.compat import RENAMED_KEYS
    from torchrl_jepa.experiment.config import renamed_message

    for arg in argv:
        key = arg.lstrip("+~").split("=", 1)[0]
        if key in RENAMED_KEYS or any(key.startswith(f"{old}.") for old in RENAMED_KEYS):
            old = next(k for k in RENAMED_KEYS if key == k or key.startswith(f"{k}."))
            print(f"error: {renamed_message(old)}", file=sys.stderr)
            raise SystemExit(2)
