"""Theorem 8 in floating point: what the controller accepts, and the margin that covers it.

The contract is stated once, in docs/floating_point.md: the controller accepts a next state at
most ACCEPTANCE times the target's hull radius outside its target (per coordinate); every state
tube of Theorem 4 is shrunk about x~_k by the factor 1 - SET_MARGIN > ACCEPTANCE, so what it
accepts lies in Theorem 4's tube (in Xo minus Xu, in Xt at k = N), which the verdict checks
exactly; inputs are clipped into their box. Centres of intersected sets are recentred at x~_k
whenever their offset is more than rounding (``needs_recentering``).
"""

from __future__ import annotations

import numpy as np

#: Largest constraint violation (scaled by 1 + |rhs|) accepted in a returned LP solution: the
#: primal feasibility tolerance every HiGHS solve runs with (``setreps.lp``).
FEASIBILITY_TOL = 1e-7
#: A next state whose gauge in the controller's target is at most 1 + GAUGE_TOL counts as
#: inside (solver precision); it is re-solved with the target scaled by that gauge.
GAUGE_TOL = 1e-7
#: How far outside its target (relative to the target's hull radius, per coordinate) a next
#: state accepted by the controller can lie: the LP's row tolerance and the gauge tolerance,
#: each of which can act on the factors and on the next state's coordinates.
ACCEPTANCE = 2.0 * (FEASIBILITY_TOL + GAUGE_TOL)
#: Hull radii below MIN_SCALE times the largest are floored when an LP is scaled into a set's
#: own coordinates (the controller's target frame, the certifier's gauges), so every scale is > 0.
MIN_SCALE = 1e-12
#: Every state tube T_x,k (Theorem 4) is shrunk about x~_k by the factor 1 - SET_MARGIN.
SET_MARGIN = 1e-6

assert SET_MARGIN > ACCEPTANCE, "the margin must cover what the controller accepts"

#: Co-centredness an eq. (12)-type intersection requires of its input (offset of the set's
#: centre from the box's, relative to 1 + |c|): the residual offset shrinks the box (Lemma 2)
#: and the result is recentred; a larger offset is not rounding but a wrong operator
#: (ContractError). Used by every backend whose intersection needs a centre.
CENTER_TOL = 1e-6
#: Singular values (or |R_ii| of a pivoted QR) below RANK_TOL times the largest count as zero:
#: the matrix is then rank deficient and a closed form that needs full rank (Lemma 6, Lemma 7,
#: the CZ difference, the CZ constraint rows) does not apply.
RANK_TOL = 1e-10
#: Generators (or factors) scaled by less than DEAD_GENERATOR are dropped, i.e. their factor
#: fixed at 0: a subset, so still inner.
DEAD_GENERATOR = 1e-12

#: An offset of a set's centre from x~_k of at most this many ulps of (1 + |x~_k|) is left as
#: it is; a larger one is removed by recentring (eq. 12 needs co-centred sets, and the offset
#: would otherwise be amplified by A_k^{-1} at every step).
RECENTER_ULPS = 4.0


def needs_recentering(offset: np.ndarray, center: np.ndarray) -> bool:
    """Whether a centre offset is more than rounding (``RECENTER_ULPS``)."""
    scale = 1.0 + float(np.abs(center).max(initial=0.0))
    return bool(float(np.abs(offset).max(initial=0.0)) > RECENTER_ULPS * np.finfo(float).eps * scale)
