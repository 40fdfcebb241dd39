"""Cheap input checks shared by the encoders, :class:`LatentGoalEnv` and the MPPI planner.

Both checks cost at most one pass over the data on the happy path (:func:`check_finite`: one
``sum``; :func:`check_pixels`: nothing for uint8, one ``aminmax`` for floats) and do the slower
work of locating the problem only when they fail.
"""

from __future__ import annotations

import math

import torch

__all__ = ["MAX_REPORTED_ROWS", "check_finite", "check_pixels", "nonfinite_rows"]

#: At most this many offending batch rows are listed in an error message.
MAX_REPORTED_ROWS = 10


def nonfinite_rows(x: torch.Tensor) -> list[int] | list[tuple[int, ...]]:
    """Batch rows of ``x [*B, F]`` holding a NaN or inf (ints for one batch dim, else tuples)."""
    bad = ~torch.isfinite(x.detach()).all(-1)  # [*B]
    idx = bad.nonzero().tolist()
    return [i[0] for i in idx] if bad.ndim == 1 else [tuple(i) for i in idx]


def _format_rows(rows: list) -> str:
    shown = ", ".join(map(str, rows[:MAX_REPORTED_ROWS]))
    if len(rows) <= MAX_REPORTED_ROWS:
        return f"[{shown}]"
    return f"[{shown}, ... +{len(rows) - MAX_REPORTED_ROWS} more]"


def check_finite(x: torch.Tensor, what: str, hint: str = "") -> None:
    """Raise a ``ValueError`` naming ``what`` and the offending rows if ``x`` has NaN or inf.

    Args:
        x: ``[*B, F]`` (rows are indices into the batch dims ``*B``) or ``[F]`` (no rows).
            Non-floating tensors always pass.
        what: the input's name with its tensordict key, e.g. ``'goal latent "goal_latent"'``.
        hint: appended after ``"; "``: what to check or do.

    Example message: ``goal latent "goal_latent" is not finite in batch rows [3, 7] (NaN or
    inf); ...``.

    Fast path: a finite ``x.sum()`` proves every entry finite (one reduction, ~15x cheaper than
    ``isfinite(x).all()`` on CPU); only a non-finite sum (a NaN / inf, or an overflow of huge
    finite values) runs the exact per-row check.
    """
    if not x.is_floating_point() or math.isfinite(x.detach().sum()):
        return
    if x.ndim < 2:
        if bool(torch.isfinite(x).all()):
            return
        where = ""
    else:
        rows = nonfinite_rows(x)
        if not rows:
            return  # the sum overflowed, every entry is finite
        where = f" in batch rows {_format_rows(rows)}"
    tail = f"; {hint}" if hint else ""
    raise ValueError(f"{what} is not finite{where} (NaN or inf){tail}")


def check_pixels(pixels: torch.Tensor, name: str = "pixels") -> None:
    """Check the pixel contract of the encoders: uint8, or float frames in [0, 255].

    - ``uint8``: accepted with no pass over the data (the training path).
    - other integer dtypes (int64...), bool, complex: ``TypeError``.
    - float: one ``aminmax`` pass; ``ValueError`` for NaN/inf, for values below 0 or above 255,
      and for frames that look like ``[0, 1]`` floats (max <= 1 while not all zero). All-zero
      float frames are accepted.

    Shapes are not checked here (the encoder does it).
    """
    if pixels.dtype == torch.uint8:
        return
    if not pixels.is_floating_point():
        fix = ""
        if not (pixels.dtype == torch.bool or pixels.is_complex()):
            fix = "; convert with .to(torch.uint8) after checking the range"
        raise TypeError(f"{name} must be uint8 or float in [0, 255], got {pixels.dtype}{fix}")
    if pixels.numel() == 0:
        return
    lo, hi = (float(v) for v in torch.aminmax(pixels.detach()))
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"{name} contain NaN or inf values; the frames must be finite")
    if lo < 0.0 or hi > 255.0:
        raise ValueError(
            f"{name} must be uint8 or float in [0, 255], got float values in [{lo:.4g}, {hi:.4g}]; "
            "rescale or clamp the frames to [0, 255] (or pass uint8)"
        )
    if hi <= 1.0 and hi > 0.0:
        raise ValueError(
            f"{name} look like float frames in [0, 1] (values in [{lo:.4g}, {hi:.4g}]), but the "
            "encoder expects [0, 255] (it divides by 255 itself); multiply by 255 (or pass uint8)"
        )
