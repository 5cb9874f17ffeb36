"""Typed errors raised by navenv.

Every error subclasses a builtin (``ValueError`` or ``TypeError``) so that callers who do not know
navenv can still catch it, and a navenv base class so that callers who do can catch all of them.
Messages name the argument, what was wrong and what is allowed.
"""

from __future__ import annotations

__all__ = [
    "ActionError",
    "ArgumentTypeError",
    "GraphError",
    "InvalidArgumentError",
    "NavenvError",
    "NonMinimumPhaseError",
    "NotHurwitzError",
    "RelativeDegreeError",
    "ShapeError",
    "StepSizeError",
    "UncertaintyError",
    "UnknownNameError",
]


class NavenvError(Exception):
    """Base class of every error navenv raises on purpose."""


class InvalidArgumentError(NavenvError, ValueError):
    """An argument has the right type but a value that is not allowed."""


class ArgumentTypeError(NavenvError, TypeError):
    """An argument has a type that is not allowed."""


class ShapeError(InvalidArgumentError):
    """An array argument has the wrong shape."""


class NotHurwitzError(InvalidArgumentError):
    """A matrix that must be Hurwitz (all eigenvalues in the open left half-plane) is not."""


class RelativeDegreeError(InvalidArgumentError):
    """``C B`` is singular: relative degree above one, which navenv does not support."""


class NonMinimumPhaseError(InvalidArgumentError):
    """``Hbar(s) = C (sI - A_m)^{-1} B`` has invariant zeros outside the open left half-plane."""


class GraphError(InvalidArgumentError):
    """A communication graph is malformed (self-loops, unknown nodes, bad weights, ...)."""


class UnknownNameError(InvalidArgumentError):
    """A name (uncertainty, scenario, trigger, channel, ...) is not registered."""


class StepSizeError(InvalidArgumentError):
    """A substep or decision period is not allowed (too large for stability, not a divisor, ...)."""


class UncertaintyError(InvalidArgumentError):
    """An uncertainty returned the wrong shape or non-finite values."""


class ActionError(InvalidArgumentError):
    """An action given to the environment is missing, extra, non-finite or out of range."""
