"""One error hierarchy for setreps.

Every error names its cause and where it happened (a step ``k``, a file and key, an array
name). Nothing in the toolkit turns one of these conditions into a set or a control silently:
a solver failure, an empty backward set or an infeasible controller LP always raises.

``SetrepsError`` is the root. Errors caused by what the user handed in derive from
``InputError`` (and from ``ValueError``, so generic handlers still work); errors that arise
while computing derive from ``ComputationError``.
"""

from __future__ import annotations

from typing import Any


class SetrepsError(Exception):
    """Root of every error raised by setreps. An error raised within a step of the backward
    recursion carries that ``step`` and the chain computed before it (``partial``: a
    ``BackwardResult`` with Lambda_{k+1..N}), so that a failed run still reports what it did."""

    step: int | None = None
    partial: Any = None


# ---------------------------------------------------------------------------------------------
# Bad input
# ---------------------------------------------------------------------------------------------


class InputError(SetrepsError, ValueError):
    """Something handed to setreps is malformed."""


class ShapeError(InputError):
    """An array has the wrong shape (the message names the array and both shapes)."""


class NonFiniteError(InputError):
    """An array holds NaN or an infinity where finite numbers are required."""


class BoxError(InputError):
    """A hyper-rectangle is inverted (some lower bound exceeds its upper bound) or malformed."""


class SpecError(InputError):
    """The reach-avoid specification violates Assumption 2 or 3 of the paper."""


class NominalTrajectoryError(InputError):
    """The nominal trajectory violates eq. (2); ``step`` is the offending k (or None)."""

    def __init__(self, message: str, step: int | None = None, condition: str = "") -> None:
        super().__init__(message)
        self.step = step
        self.condition = condition


class ModelError(InputError):
    """The system model is malformed (unknown symbol, wrong number of equations, ...)."""


class SingularJacobianError(ModelError):
    """Assumption 1 fails: A_k = D_x f(x~_k, u~_k) is singular (or numerically so) at step k."""

    def __init__(self, message: str, step: int) -> None:
        super().__init__(message)
        self.step = step


class NotAffineInControlError(ModelError):
    """The affine-in-control relaxation of eq. (15) was asked for a system that is not."""


class ExpressionError(InputError):
    """An expression string is not in the whitelist grammar (never evaluated)."""


class StudyFileError(InputError):
    """A study file has an unknown key, a value of the wrong type, or a missing entry."""


class SetFileError(InputError):
    """A set file in another tool's format (a CORA-layout .mat file, a ZonoOpt JSON file) lacks
    a field, holds an array of the wrong shape, or holds a set that the format or the chosen
    backend cannot represent (``setreps.exchange``); the message names the file, the variable
    and the cause."""


class SetClassError(SetFileError):
    """A set in a file is of a class (CORA ``zonotope``, ``conZonotope``, ``polytope``,
    ``ellipsoid``, ``interval``; ZonoOpt ``Zono``, ``ConZono``) that the chosen backend does
    not hold exactly, or a backend's set has no counterpart in the format."""


class UnknownBackendError(InputError, LookupError):
    """No set backend of that name is registered."""


class BackendLoadError(SetrepsError):
    """A registered backend's entry point could not be imported."""


class ContractError(SetrepsError):
    """A backend does not honour the backend contract (missing operator, wrong tag, ...)."""


# ---------------------------------------------------------------------------------------------
# Failures while computing
# ---------------------------------------------------------------------------------------------


class ComputationError(SetrepsError):
    """A computation could not produce a valid result."""


class SolverError(ComputationError):
    """An LP/SDP solver returned a status other than optimal, or a solution that fails its
    residual check. Never converted into a set or a control."""

    def __init__(self, message: str, status: str = "") -> None:
        super().__init__(message)
        self.status = status


class EmptyBackwardSetError(ComputationError):
    """Theorem 8 recursion: at step ``step`` no candidate box of Algorithm 1 gave a non-empty
    set (for example Lemma 6's condition fails for every candidate). ``evaluated``: the
    candidates tried; ``diagnosis``: why, per coordinate (``setreps.diagnosis``)."""

    step: int

    def __init__(self, message: str, step: int, evaluated: int = 1) -> None:
        super().__init__(message)
        self.step = step
        self.evaluated = evaluated
        self.diagnosis: dict[str, Any] | None = None


class TimeLimitError(ComputationError):
    """The backward recursion (Theorem 8) passed its time limit (``[backward] time_limit``)
    while computing Lambda_``step``; the chain computed before it is ``partial``."""

    def __init__(self, message: str, step: int | None = None) -> None:
        super().__init__(message)
        self.step = step


class ControllerError(ComputationError):
    """The tracking controller of eq. (15) could not return an input."""

    def __init__(self, message: str, step: int, gauge: float | None = None) -> None:
        super().__init__(message)
        self.step = step
        self.gauge = gauge


class StateOutsideSetError(ControllerError):
    """The controller was handed a state that is not in Lambda_k (``gauge`` > 1 measures how
    far outside: the factor by which the set must grow to contain it)."""


class ControllerInfeasibleError(ControllerError):
    """The controller LP is infeasible although the state lies in Lambda_k (up to tolerance)."""


class PlanningError(ComputationError):
    """The nominal planner found no trajectory within its budget."""
