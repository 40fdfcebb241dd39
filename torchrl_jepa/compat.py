"""Reading files written by earlier versions of the library, in one place: each shim says which
files need it and when it can go.

Run directories outlive a version (Table 2's runs span several sessions), so a change of their
format keeps the old files readable here rather than in the code that writes the new ones. Only
shims that read files in ``results/`` are kept. Part of the harness: the library never imports it.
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


#: the ``train`` keys before the group was grouped into ``train.optim`` and ``train.loss.<loss>``
#: (2026-12), each with its key since; a key under an old one (``train.value_defaults.iqe.gamma``)
#: moves with it. Stored configs of run directories are read through :func:`renamed_keys`;
#: remove once no run directory of that time is resumed, re-evaluated or tabled.
RENAMED_KEYS: dict[str, str] = {
    **{f"train.{k}": f"train.optim.{k}" for k in
       ("schedule", "lr", "warmup_steps", "min_lr_fraction", "weight_decay", "grad_clip")},
    "train.gamma": "train.loss.value.gamma",
    "train.expectile": "train.loss.value.expectile",
    "train.value_defaults": "train.loss.value.per_distance",
    "train.value_target_tau": "train.loss.value.target_tau",
    **{f"train.{k}": f"train.loss.value.{k}" for k in
       ("num_random_goals", "goals", "p_trajgoal", "p_futuregoal")},
    **{f"train.vcreg_{k}": f"train.loss.vcreg.{k}" for k in
       ("std_coeff", "cov_coeff", "over", "std_t_coeff", "sim_t_coeff")},
    "train.idm_coeff": "train.loss.idm.coeff",
    "train.idm_action_scale": "train.loss.idm.action_scale",
    "train.contrastive_temperature": "train.loss.contrastive.temperature",
    "train.prediction_target_tau": "train.loss.prediction.target_tau",
    "train.teacher_forcing": "train.loss.prediction.teacher_forcing",
}  # fmt: skip


def renamed_key(key: str) -> str:
    """Dotted ``key`` under its name since :data:`RENAMED_KEYS` (unchanged if not renamed)."""
    for old, new in RENAMED_KEYS.items():
        if key == old or key.startswith(f"{old}."):
            return new + key[len(old) :]
    return key


def renamed_keys(config: dict[str, Any]) -> dict[str, Any]:
    """A stored config (flat dotted keys, or nested groups) with the keys of
    :data:`RENAMED_KEYS` under their new names. Configs of the new form pass unchanged."""
    if not any(isinstance(v, dict) for v in config.values()):  # flat
        return {renamed_key(k): v for k, v in config.items()}
    train = config.get("train")
    if not isinstance(train, dict):
        return config
    out: dict[str, Any] = {}
    for key, value in train.items():
        path = renamed_key(f"train.{key}").split(".")[1:]
        node = out
        for part in path[:-1]:
            node = node.setdefault(part, {})
        if isinstance(value, dict) and isinstance(node.get(path[-1]), dict):
            value = {**node[path[-1]], **value}
        node[path[-1]] = value
    return {**config, "train": out}


def resolved_value_settings(flat: dict[str, Any]) -> dict[str, Any]:
    """A flat stored config (``train.loss.value.gamma`` ..., after :func:`renamed_keys`) with the
    value loss's settings as configs are stored since 2026-12-17: ``gamma`` / ``expectile`` the
    values the value loss uses (None for an approach without L_VF) and ``per_distance`` (then
    ``train.value_defaults``) None. Before, they held what was set (None: the distance's
    default) and the per-distance mapping. Configs of the new form pass unchanged; remove once no
    run directory of that time is resumed or tabled."""
    from torchrl_jepa.approaches import APPROACHES, EXTRA_APPROACHES
    from torchrl_jepa.objectives.registry import ValueSettings

    flat = renamed_keys(flat)
    approach = {**APPROACHES, **EXTRA_APPROACHES}.get(flat.get("approach.name"))
    block = "train.loss.value."
    if approach is None or f"{block}gamma" not in flat:
        return flat
    prefix = f"{block}per_distance."
    chosen: dict[str, dict[str, Any]] = {}
    for key in [k for k in flat if k.startswith(prefix)]:
        distance, _, name = key[len(prefix) :].partition(".")
        chosen.setdefault(distance, {})[name] = flat[key]
    out = {k: v for k, v in flat.items() if not k.startswith(prefix)}
    value = ValueSettings(
        gamma=flat[f"{block}gamma"], expectile=flat.get(f"{block}expectile"), per_distance=chosen
    ).resolved(approach.value_distance)  # the one place γ and τ are chosen
    out.update({f"{block}gamma": value.gamma, f"{block}expectile": value.expectile})
    out[f"{block}per_distance"] = None
    return out
