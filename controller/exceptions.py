"""Exceptions raised by the controller synthesis library."""

from __future__ import annotations

__all__ = [
    "BoundViolatedError",
    "InfeasibleError",
    "NotStabilizingError",
    "SolverInaccurateError",
    "SynthesisError",
]


class SynthesisError(RuntimeError):
    """Base class: a controller could not be synthesised or failed its a-posteriori check."""


class InfeasibleError(SynthesisError):
    """The design problem has no solution (e.g. a level gamma below the achievable optimum)."""


class NotStabilizingError(SynthesisError):
    """The computed gain leaves a closed-loop pole (of some vertex) with real part >= 0."""


class BoundViolatedError(SynthesisError):
    """A checked property (true norm, pole region, gain bound) exceeds its guaranteed bound."""


class SolverInaccurateError(SynthesisError):
    """The solver failed, stopped early, or returned a point that does not satisfy the LMIs."""
