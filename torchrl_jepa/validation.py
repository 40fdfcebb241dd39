"""Validation of config dataclasses: every field's type from its annotation, then ranges.

Each config's ``__post_init__`` calls :func:`check_types` first, then states its ranges with
:func:`check_range`; the messages name the field and the valid range, and the recipe's
``load_config`` prefixes the group (``planner.num_samples must be >= 1, got 0``).
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from typing import Any

__all__ = ["FieldError", "check_range", "check_types"]


class FieldError(ValueError):
    """A config field's value is invalid; ``field`` names it (the message starts with it), so
    a caller prefixes its group (``planner.num_samples must be >= 1``) without parsing text."""

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


def _accepts(value: Any, hint: Any) -> bool:
    origin = typing.get_origin(hint)
    if hint is Any:
        return True
    if origin in (typing.Union, types.UnionType):
        return any(_accepts(value, h) for h in typing.get_args(hint))
    if hint is type(None):
        return value is None
    if hint is bool:
        return isinstance(value, bool)
    if hint is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if hint is float:  # an int is a valid float (``train.optim.lr=1``); NaN is not a setting
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        return ok and not math.isnan(value)
    if origin in (tuple, list):
        args = [a for a in typing.get_args(hint) if a is not Ellipsis]
        return isinstance(value, (tuple, list)) and all(_accepts(v, args[0]) for v in value)
    if isinstance(hint, type):
        return isinstance(value, hint)
    return True  # other annotations (callables, ...) are checked by their users


def _describe(hint: Any) -> str:
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        return " or ".join(_describe(h) for h in typing.get_args(hint))
    if hint is type(None):
        return "null"
    if typing.get_origin(hint) in (tuple, list):
        return f"a list of {_describe(typing.get_args(hint)[0])}"
    return {bool: "true/false", int: "an integer", float: "a number", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


def check_types(config: Any) -> None:
    """Raise ``ValueError`` naming the first field of dataclass ``config`` whose value does not
    match its annotation (``lr must be a number, got 'abc'``)."""
    hints = typing.get_type_hints(type(config))
    for field in dataclasses.fields(config):
        value, hint = getattr(config, field.name), hints[field.name]
        if not _accepts(value, hint):
            raise FieldError(field.name, f"{field.name} must be {_describe(hint)}, got {value!r}")
        if isinstance(value, float) and math.isinf(value):  # no setting is infinite
            raise FieldError(field.name, f"{field.name} must be finite, got {value!r}")


#: the largest seed: torch.Generator.manual_seed takes at most 64 bits (seed + offsets stay below)
MAX_SEED = 2**63 - 1


def check_range(
    name: str,
    value: float | None,
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
) -> None:
    """Raise ``ValueError`` unless ``value`` (None passes) lies in the interval from ``low`` to
    ``high`` (closed unless ``low_open`` / ``high_open``; None: unbounded)."""
    if value is None:
        return
    below = low is not None and (value <= low if low_open else value < low)
    above = high is not None and (value >= high if high_open else value > high)
    if not (below or above):
        return
    if high is None:
        raise FieldError(name, f"{name} must be {'>' if low_open else '>='} {low}, got {value!r}")
    if low is None:
        raise FieldError(name, f"{name} must be {'<' if high_open else '<='} {high}, got {value!r}")
    left, right = "(" if low_open else "[", ")" if high_open else "]"
    raise FieldError(name, f"{name} must lie in {left}{low}, {high}{right}, got {value!r}")
