"""A run's identity: the settings that make its numbers, and how two runs' settings differ.

A run directory belongs to the :func:`result_config` of the run that made it: every setting of
the resolved recipe config except :data:`IGNORED_KEYS`, which cannot change results. A change of
:data:`EVALUATION_KEYS` only re-evaluates a trained model; :data:`NOT_BIT_EXACT_KEYS` change the
numbers in their last digits only. A run that starts from another's encoder phase
(``train.encoder_from``) may differ from it in :data:`PREDICTOR_PHASE_KEYS` only
(:func:`encoder_phase_differences`).
"""

from __future__ import annotations

from typing import Any

from torchrl_jepa import compat

# settings that cannot change a run's numbers (where it logs, how fast it runs, progress)
IGNORED_KEYS = (
    "resume",
    "force",
    "run_dir",
    "device",  # where it computes (a GPU-trained run may be evaluated on a CPU)
    "hydra",
    "logger",
    "data.root",
    "data.workers",
    "train.threads",
    "train.checkpoint_every",
    "train.compile",
    "eval.plots",
)


# ignored keys with which float results are reproducible only bit for bit at the same value
# (thread count and compilation change the order of float reductions; so does another device)
NOT_BIT_EXACT_KEYS = ("train.threads", "train.compile", "device")


# settings that change only the evaluation of a trained model: a finished run whose directory is
# re-entered with other values of these is re-evaluated from its final checkpoint, not retrained
EVALUATION_KEYS = (
    "planner",
    "eval.seed",
    "eval.episodes",
    "eval.replan_every",
    "eval.chunk",
    "eval.value_pairs",
    "eval.probe_frames",
    "eval.prediction_problems",
)


# keys added after runs were stored, each with the value that behaves as the library did before
# it: a stored config without one is compared as if it held that value, so that a directory of
# the flat model never passes for a spatial run's (keys missing on one side are skipped otherwise)
ADDED_KEY_DEFAULTS: dict[str, Any] = {
    "model.kind": "flat",
    "data.source": "disk",
    "task.noise": 0.0,
    "task.door_closed": 0.0,
    "task.train_layouts": 0,
    "task.split": "test",
    "train.loss.value.random_goals": "dataset",
    "train.loss.prediction.distance_coeff": 0.0,
    "train.encoder_from": None,
    "model.spatial_predictor_layers": 3,
    "train.loss.prediction.wall_weight": 1.0,
    "model.spatial_layout_grid": 0,
}

# settings that only the predictor phase of a Sep approach, planning or evaluation read (beside
# IGNORED_KEYS, which result_config drops): every other key may change what the encoder phase
# learns, so a run that starts from another's encoder phase (train.encoder_from) must agree with
# that run on all of them. The model keys are the predictor's (ModelConfig); scale_name is a label
PREDICTOR_PHASE_KEYS = (
    "train.predictor_steps",
    "train.loss.prediction",
    "train.encoder_from",  # where the encoder came from, not what it learned
    "model.predictor_hidden",
    "model.predictor_residual",
    "model.spatial_predictor_channels",
    "model.spatial_predictor_layers",
    "planner",
    "eval",
    "task.episode_length",  # the time limit of an evaluation episode
    "scale_name",
)

# keys that only a streamed dataset reads (data.source=stream): dropped from a disk run's identity
STREAM_DATA_KEYS = (
    "data.stream_capacity",
    "data.stream_refresh",
    "data.stream_refresh_every",
)

# keys that only the spatial model reads: dropped from a flat run's identity (they change nothing)
SPATIAL_MODEL_KEYS = (
    "model.map_channels",
    "model.map_size",
    "model.spatial_predictor_channels",
    "model.spatial_predictor_layers",
    "model.spatial_head_dim",
    "model.spatial_layout_grid",
)


def is_under(key: str, prefixes: tuple[str, ...]) -> bool:
    """Whether dotted ``key`` is one of ``prefixes`` or lies below one."""
    return any(key == k or key.startswith(f"{k}.") for k in prefixes)


def flatten(config: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """A nested config as ``{"dotted.key": leaf value}``."""
    out: dict[str, Any] = {}
    for key, value in config.items():
        name = f"{prefix}.{key}" if prefix else str(key)
        out.update(flatten(value, name) if isinstance(value, dict) else {name: value})
    return out


def result_config(config: dict[str, Any]) -> dict[str, Any]:
    """``config`` (a resolved recipe config) flattened to dotted keys, without
    :data:`IGNORED_KEYS` (tuples as lists, as JSON stores them)."""
    flat = {
        key: list(value) if isinstance(value, tuple) else value
        for key, value in compat.renamed_keys(flatten(config)).items()
        if not is_under(key, IGNORED_KEYS)
    }
    if not flat.get("eval.curve_steps", True):  # no curve: its episode count is unused
        flat.pop("eval.curve_episodes", None)
    if flat.get("model.kind", "flat") == "flat":  # the spatial model's settings are unused
        for key in SPATIAL_MODEL_KEYS:
            flat.pop(key, None)
    if flat.get("data.source", "disk") == "disk":  # the stream's settings are unused
        for key in STREAM_DATA_KEYS:
            flat.pop(key, None)
    return compat.resolved_value_settings(flat)


def _added_defaults(keys) -> dict[str, Any]:
    """The :data:`ADDED_KEY_DEFAULTS` among ``keys``, and None for each key of a
    ``planner.<name>`` block (added 2026-12; null is the task's setting, as before them)."""
    from torchrl_jepa.planners.registry import PLANNERS

    out = {k: v for k, v in ADDED_KEY_DEFAULTS.items() if k in keys}
    for key in keys:
        parts = key.split(".")
        if len(parts) == 3 and parts[0] == "planner" and parts[1] in PLANNERS:
            out[key] = None
    return out


def differing_keys(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """The keys of two :func:`result_config` dicts whose values differ.

    Keys only one side has are skipped: a key added by a later version of the library defaults
    to the behaviour before it, so a directory written before it still matches. A key of
    :data:`ADDED_KEY_DEFAULTS` (or of a ``planner.<name>`` block) that one side lacks is compared
    at its default value.
    """
    old = {**_added_defaults(new.keys() - old.keys()), **old}
    new = {**_added_defaults(old.keys() - new.keys()), **new}
    return [key for key in sorted(old.keys() & new.keys()) if old[key] != new[key]]


def config_differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    """``"key: old -> new"`` for every :func:`differing_keys` key (a ``bf16`` one says that
    ``bf16=auto`` resolves per machine)."""
    lines = []
    for key in differing_keys(old, new):
        line = f"{key}: {old[key]!r} -> {new[key]!r}"
        if key.endswith(".bf16"):
            line += (
                f" (bf16=auto picks per CPU/GPU and picked {new[key]} here: pass"
                f" {key}={str(old[key]).lower()} to continue the run as it was made)"
            )
        lines.append(line)
    return lines


def encoder_phase_differences(source: dict[str, Any], run: dict[str, Any]) -> list[str]:
    """:func:`config_differences` of two :func:`result_config` dicts (a finished run's and one
    that would start from its encoder phase) on the keys that a Sep encoder phase may read: all
    but :data:`PREDICTOR_PHASE_KEYS`. Empty: the two encoder phases are the same."""

    def encoder_keys(config: dict[str, Any]) -> dict[str, Any]:
        return {k: v for k, v in config.items() if not is_under(k, PREDICTOR_PHASE_KEYS)}

    return config_differences(encoder_keys(source), encoder_keys(run))
