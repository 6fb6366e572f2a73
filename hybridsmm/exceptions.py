"""One exception hierarchy for hybridsmm.

Every message names the offending value and, where one exists, the remedy.
"""

from __future__ import annotations

__all__ = [
    "HybridSMMError",
    "ShapeError",
    "NonFiniteError",
    "UnknownNameError",
    "URDFError",
    "NotPositiveDefiniteError",
    "StructureError",
    "SolverError",
    "DataError",
    "CheckpointError",
    "DifferentiabilityError",
    "InvalidParameterError",
]


class HybridSMMError(Exception):
    """Base class of every error raised by hybridsmm."""


class ShapeError(HybridSMMError, ValueError):
    """An array has the wrong shape or the wrong number of trailing dimensions."""


class NonFiniteError(HybridSMMError, ValueError):
    """An input contains NaN or Inf."""


class UnknownNameError(HybridSMMError, LookupError):
    """A name (system, joint, integrator, model kind, ...) is not known.

    The message lists the valid names.
    """

    def __str__(self) -> str:  # LookupError would otherwise quote the message like a KeyError
        return str(self.args[0]) if self.args else ""


class URDFError(HybridSMMError, ValueError):
    """A URDF is missing, malformed or physically invalid (non-positive mass, non-PD inertia)."""


class NotPositiveDefiniteError(HybridSMMError, ValueError):
    """A matrix that must be symmetric positive definite is not."""


class StructureError(HybridSMMError, TypeError):
    """A controller or method needs mechanical structure that the model does not have.

    Raised, e.g., when feedback linearisation is asked of a black-box model.
    """


class SolverError(HybridSMMError, RuntimeError):
    """A numerical solver failed (QP, SQP, Riccati recursion)."""


class DataError(HybridSMMError, ValueError):
    """A dataset is malformed: wrong shapes, NaN/Inf, mismatched time step or system."""


class CheckpointError(HybridSMMError, RuntimeError):
    """A checkpoint is corrupt, or does not match the model or config it is loaded into."""


class DifferentiabilityError(HybridSMMError, RuntimeError):
    """A derivative that a term cannot provide was requested (e.g. second derivatives of
    Pinocchio-backed terms, which are first-order differentiable only)."""


class InvalidParameterError(HybridSMMError, ValueError):
    """A parameter or option has a value outside its valid range, or values that
    contradict each other (e.g. a lower bound above the upper bound)."""
