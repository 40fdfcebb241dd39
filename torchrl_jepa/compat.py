"""Reading files written by earlier versions of the library, in one place: each shim says which
files need it and when it can go.

Run directories and checkpoints outlive a version (Table 2's runs span several sessions), so a
change of their format keeps the old files readable here rather than in the code that writes
the new ones.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

# ---- run directories


def config_from_metrics(metrics_path: Path) -> dict[str, Any] | None:
    """The resolved config a finished run's ``metrics.json`` holds: the owner of a directory
    written before ``config.json`` existed (2026-11). Remove once every run directory in use has
    a ``config.json``."""
    try:
        stored = json.loads(metrics_path.read_text()).get("config")
    except (OSError, ValueError, AttributeError):
        return None
    return stored if isinstance(stored, dict) else None


def resolved_value_settings(flat: dict[str, Any]) -> dict[str, Any]:
    """A flat stored config (``train.gamma`` ...) with the value loss's settings as configs are
    stored since 2026-12-17: ``train.gamma`` / ``train.expectile`` the values the value loss uses
    (None for an approach without L_VF) and ``train.value_defaults`` None. Before, they held what
    was set (None: the distance's default) and the ``value_defaults`` mapping. Configs of the new
    form pass unchanged; remove once no run directory of that time is resumed or tabled."""
    from torchrl_jepa.approaches import APPROACHES, EXTRA_APPROACHES
    from torchrl_jepa.training.config import VALUE_DEFAULTS

    approach = {**APPROACHES, **EXTRA_APPROACHES}.get(flat.get("approach.name"))
    if approach is None or "train.gamma" not in flat:
        return flat
    prefix = "train.value_defaults."
    chosen: dict[str, dict[str, Any]] = {}
    for key in [k for k in flat if k.startswith(prefix)]:
        distance, _, name = key[len(prefix) :].partition(".")
        chosen.setdefault(distance, {})[name] = flat[key]
    out = {k: v for k, v in flat.items() if not k.startswith(prefix)}
    out["train.value_defaults"] = None
    distance = approach.value_distance
    for name in ("gamma", "expectile"):
        key = f"train.{name}"
        if distance is None:
            out[key] = None
        elif out.get(key) is None:
            out[key] = float({**VALUE_DEFAULTS[distance], **chosen.get(distance, {})}[name])
    return out


def metrics_history(value: Any) -> list[dict]:
    """``metrics.previous.json`` as a list: before 2026-12-16 it held one earlier evaluation (a
    dict). Remove once no directory of that time is re-evaluated."""
    return value if isinstance(value, list) else [value]


def load_hydra_run_config(run_dir: Path, config_dir: str | Path | None, device: str | None):
    """The :class:`~torchrl_jepa.experiment.config.RunConfig` of a run directory written before
    ``config.full.json`` existed (2026-12-16): the recipe's config (``recipes/config`` beside the
    package, or ``config_dir``) composed with the run's ``hydra/overrides.yaml`` — the checkout's
    defaults, not necessarily the run's. Remove once no such directory is diagnosed or probed."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from torchrl_jepa.experiment.config import load_config
    from torchrl_jepa.tasks import register_config_resolvers

    register_config_resolvers()
    config_dir = Path(config_dir or Path(__file__).resolve().parents[1] / "recipes" / "config")
    overrides = list(OmegaConf.load(run_dir / "hydra" / "overrides.yaml"))
    if device is not None:
        overrides = [o for o in overrides if not o.startswith("device=")] + [f"device={device}"]
    with initialize_config_dir(config_dir=str(config_dir), version_base="1.3"):
        return load_config(compose("offline_vf_jepa", overrides=overrides))


# ---- checkpoints


def without_unused_targets(state: dict[str, Any], own_keys) -> dict[str, Any]:
    """A loss module's checkpointed state without the target-encoder entries the module does not
    have: checkpoints written before the value loss took its τ = 1 target as a stop-gradient
    (2026-12, the same values) still load. Remove once no such checkpoint is resumed."""
    return {
        k: v for k, v in state.items() if k in own_keys or ".target_encoder_params." not in f".{k}"
    }
