"""Theorem 8 in floating point: what the controller accepts, and the margin that covers it.

Theorem 8 promises z_{k+1} in Lambda_{k+1} for every z_k in Lambda_k; the controller of eq. (15)
finds its input with an LP whose solution is accepted up to a tolerance, so the next state it
accepts can lie slightly outside its target Phi_k. The contract, in one place:

1. **Acceptance.** The controller's LPs are written in the target's own coordinates
   z = diag(d)^{-1}(x+ - c) (c the target's centre, d its interval-hull radius) and accept a
   point that violates a row by at most ``FEASIBILITY_TOL`` (setreps.lp); a next state whose
   target gauge is at most 1 + ``GAUGE_TOL`` is re-solved with the target scaled by that gauge.
   Both together put an accepted next state at most ``ACCEPTANCE = 2 (FEASIBILITY_TOL +
   GAUGE_TOL)`` times d_i outside its target in coordinate i, and d_i is at most the radius of
   the state tube T_x,k+1 (Lambda_{k+1} lies in it).
2. **Margin.** Every state tube of Theorem 4 is shrunk about x~_k by the factor
   1 - ``SET_MARGIN`` before the recursion uses it (``setreps.tubes``), Lambda_N = T_x,N
   included. SET_MARGIN exceeds ACCEPTANCE, so an accepted next state lies in Theorem 4's own
   tube: inside Xo minus Xu for k < N and inside Xt at k = N, which is what the rollout verdict
   checks, exactly (``ReachAvoidSpec.is_safe``, ``Box.contains`` with no tolerance).
3. **Inputs.** An accepted input is clipped into its input box (T_u,k or U), so u_k is in U
   exactly; the move is below the solver tolerance and covered by the same margin.

The margin costs a relative 1e-6 of every set. A state that the controller is handed counts as
inside Lambda_k when its gauge is at most 1 + GAUGE_TOL (``TrackingController``).
"""

from __future__ import annotations

import numpy as np

from .lp import FEASIBILITY_TOL

#: A next state whose gauge in the controller's target is at most 1 + GAUGE_TOL counts as
#: inside (solver precision); it is re-solved with the target scaled by that gauge.
GAUGE_TOL = 1e-7
#: How far outside its target (relative to the target's hull radius, per coordinate) a next
#: state accepted by the controller can lie: the LP's row tolerance and the gauge tolerance,
#: each of which can act on the factors and on the next state's coordinates.
ACCEPTANCE = 2.0 * (FEASIBILITY_TOL + GAUGE_TOL)
#: Every state tube T_x,k (Theorem 4) is shrunk about x~_k by the factor 1 - SET_MARGIN.
SET_MARGIN = 1e-6

assert SET_MARGIN > ACCEPTANCE, "the margin must cover what the controller accepts"

#: An offset of a set's centre from x~_k of at most this many ulps of (1 + |x~_k|) is left as
#: it is; a larger one is removed by recentring (eq. 12 needs co-centred sets, and the offset
#: would otherwise be amplified by A_k^{-1} at every step).
RECENTRE_ULPS = 4.0


def needs_recentring(offset: np.ndarray, center: np.ndarray) -> bool:
    """Whether a centre offset is more than rounding (``RECENTRE_ULPS``)."""
    scale = 1.0 + float(np.abs(center).max(initial=0.0))
    return float(np.abs(offset).max(initial=0.0)) > RECENTRE_ULPS * np.finfo(float).eps * scale
