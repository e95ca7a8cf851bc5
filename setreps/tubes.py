"""State and input tubes of Theorem 4 (Section IV-A).

T_x,N = H(x~_N, Xt), T_x,k = R(x~_k, Xo, Xu, alpha) for k < N, T_u,k = H(u~_k, U); they
satisfy eq. (3). Computed for all k at once (vectorized over the trajectory). The state tubes
are shrunk about x~_k by the factor 1 - SET_MARGIN, which covers what the controller accepts
(``setreps.tolerances``: Theorem 8 in floating point); they still satisfy eq. (3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .boxes import Box, corollary1_R_radius, lemma2_H_radius
from .errors import NominalTrajectoryError, SpecError
from .spec import ReachAvoidSpec
from .tolerances import SET_MARGIN
from .trajectory import NominalTrajectory


@dataclass(frozen=True, eq=False)
class Tubes:
    """Radii of the tubes: ``x_radius`` (N+1, n) about x~_k (Theorem 4's shrunk by the factor
    1 - SET_MARGIN) and ``u_radius`` (N, m) about u~_k."""

    x_center: np.ndarray
    u_center: np.ndarray
    x_radius: np.ndarray
    u_radius: np.ndarray
    alpha: float

    def state_box(self, k: int) -> Box:
        return Box.from_center_radius(self.x_center[k], self.x_radius[k], name=f"T_x,{k}")

    def input_box(self, k: int) -> Box:
        return Box.from_center_radius(self.u_center[k], self.u_radius[k], name=f"T_u,{k}")


def compute_tubes(traj: NominalTrajectory, spec: ReachAvoidSpec, alpha: float) -> Tubes:
    """Theorem 4. Raises if some state tube would have zero radius (eq. (3) needs > 0), which
    happens only for trajectories that violate eq. (2)."""
    if not 0.0 <= alpha < 1.0:
        raise SpecError(f"Theorem 4 needs alpha in [0, 1), got {alpha}")
    if alpha == 0.0 and spec.unsafe:
        raise SpecError("Theorem 4 with alpha = 0 and unsafe boxes gives tubes of zero radius "
                        "(the slabs of Lemma 3 have width 0): choose alpha in (0, 1)")
    x_r = np.empty_like(traj.x)
    x_r[:-1] = corollary1_R_radius(traj.x[:-1], spec.operating, spec.unsafe, alpha)
    x_r[-1] = lemma2_H_radius(traj.x[-1], spec.target)
    x_r *= 1.0 - SET_MARGIN
    u_r = lemma2_H_radius(traj.u, spec.inputs)
    bad = np.flatnonzero((x_r <= 0).any(axis=1))
    if bad.size:
        k = int(bad[0])
        raise NominalTrajectoryError(
            f"eq. (3): the state tube T_x,{k} has zero radius (x~_{k} on the boundary of Xo, Xt "
            "or an unsafe box)", step=k, condition="tube")
    bad = np.flatnonzero((u_r < 0).any(axis=1))
    if bad.size:
        k = int(bad[0])
        raise NominalTrajectoryError(f"eq. (3): u~_{k} lies outside U", step=k, condition="input")
    x_r.setflags(write=False)
    u_r.setflags(write=False)
    return Tubes(traj.x, traj.u, x_r, u_r, float(alpha))
