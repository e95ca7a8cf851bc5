"""The data every stage shares: system, spec, nominal trajectory, tubes and linearization."""

from __future__ import annotations

import time
from dataclasses import dataclass

from .linearization import Linearization, linearize
from .spec import ReachAvoidSpec
from .system import System
from .trajectory import NominalTrajectory
from .tubes import Tubes, compute_tubes


@dataclass(frozen=True, eq=False)
class TrackingProblem:
    """A validated instance of Problem 1 with its tubes (Theorem 4) and linearization (eq. 7)."""

    system: System
    spec: ReachAvoidSpec
    traj: NominalTrajectory
    tubes: Tubes
    lin: Linearization
    tubes_seconds: float

    @property
    def N(self) -> int:
        return self.traj.N


def prepare_problem(system: System, spec: ReachAvoidSpec, traj: NominalTrajectory,
                    alpha: float) -> TrackingProblem:
    """Check eq. (2), then compute the tubes (Theorem 4) and the linearization (eq. 7)."""
    traj.validate(system, spec)
    t0 = time.perf_counter()
    tubes = compute_tubes(traj, spec, alpha)
    tubes_seconds = time.perf_counter() - t0
    lin = linearize(system, traj, spec)
    return TrackingProblem(system, spec, traj, tubes, lin, tubes_seconds)
