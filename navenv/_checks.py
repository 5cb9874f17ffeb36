"""Argument checks shared by every public constructor and function (typed, named errors)."""

from __future__ import annotations

import math

import numpy as np

from navenv.errors import ArgumentTypeError, InvalidArgumentError, StepSizeError

__all__ = ["integer_ratio", "number"]


def number(value, name: str, *, allow_zero: bool = False, allow_negative: bool = False) -> float:
    """``value`` as a finite float that is positive (or non-negative / any sign), else raise."""
    if isinstance(value, np.ndarray) and value.ndim == 0:
        value = value[()]
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ArgumentTypeError(f"{name}: expected a number, got {value!r}")
    value = float(value)
    if allow_negative:
        ok, allowed = True, "finite"
    elif allow_zero:
        ok, allowed = value >= 0, "non-negative and finite"
    else:
        ok, allowed = value > 0, "positive and finite"
    if not (math.isfinite(value) and ok):
        raise InvalidArgumentError(f"{name}: must be {allowed}, got {value!r}")
    return value


def integer_ratio(numerator: float, denominator: float, what: str, fix: str) -> int:
    """``numerator / denominator`` as a positive int, or a StepSizeError saying ``what`` and
    suggesting ``fix`` (formatted with the nearest valid multiple as ``{k}``)."""
    ratio = numerator / denominator
    k = round(ratio)
    if k < 1 or abs(ratio - k) > 1e-9 * max(1.0, ratio):
        suggestion = fix.format(k=max(k, 1) * denominator)
        raise StepSizeError(f"{what} = {ratio} must be a positive integer; {suggestion}")
    return int(k)
