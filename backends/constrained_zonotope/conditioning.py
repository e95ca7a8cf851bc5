"""Reconditioning a constrained zonotope: the same set with the constraints' share taken out
of its generators (docs/operators.md#cz-conditioning).

For any n x nc matrix V, <c, G, A, b> = <c - V b, G + V A, A, b>: on every feasible factor
A xi = b, so c + G xi = (c - V b) + (G + V A) xi. With V = -G A^+ the new generators are
G (I - A^+ A), the part of G that the constraints do not determine, and the smallest in the
Frobenius norm. A backward recursion through expansive A_k^{-1} (a contracting system run
backwards) grows G by A_k^{-1} at every step while the intersections with T_x keep the set in
its tube, so G ends up many orders of magnitude larger than the set (1e10 on the chain family
of `setreps bench --scaling` at n = 4 after 180 steps): the LPs on such a representation lose
as many digits. Its projection keeps G of the set's own size.

In floating point the identity holds for the V computed, whatever its rounding; only the
evaluation of G + V A and c - V b rounds, and it is done by Dot2 (``setreps.accurate``), so
each entry is off by at most u |entry| + gamma^2 (|G| + |V| |A|). The result is then scaled about c by
1 - theta with theta = delta / rho (delta the largest row sum of those bounds, rho a radius of
a max-norm ball about c inside the original set: the result's certified inscribed radius less
delta, since a convex set whose delta-neighbourhood holds a ball of radius rho' holds the
concentric ball of radius rho' - delta): every point of the scaled set is
(1 - theta) x + theta c + (1 - theta) e with x in the set and |e| <= delta, and
c + (1 - theta) e / theta lies in the ball of radius rho about c, inside the set; so the result
is a subset. It needs b = 0 (then c is in the set) and theta < MAX_SHRINK; otherwise the
set is returned as it is.
"""

from __future__ import annotations

import numpy as np

from setreps.accurate import UNIT_ROUNDOFF, dot2_product_add, gamma

from .value import ConstrainedZonotope

#: A reconditioning whose rounding would shrink the set by this fraction or more is not made
#: (it would cost more than the margins of docs/floating_point.md).
MAX_SHRINK = 1e-6
#: A failure report notes the CZ's conditioning when its generators exceed the set by more
#: than this (``generator_excess``): about half of double precision's digits are gone.
NOTE_EXCESS = 1e8


def generator_excess(s: ConstrainedZonotope, radius: np.ndarray) -> float:
    """max_i sum_j |G_ij| / radius_i: how many times the zonotope part exceeds the set (given
    its interval-hull radius) in its worst coordinate; 1 for a zonotope's own hull."""
    rows = np.abs(s.G).sum(axis=1)
    return float(np.max(rows / np.maximum(radius, np.finfo(float).tiny)))


def reconditioned(s: ConstrainedZonotope) -> ConstrainedZonotope:
    """The same set with generators G (I - A^+ A), pulled inside its rounding (module
    docstring); ``s`` itself if it has no constraints, b != 0 or no certified inscribed ball."""
    if s.num_constraints == 0 or np.any(s.b != 0):
        return s
    V = -np.linalg.lstsq(s.A.T, s.G.T, rcond=None)[0].T
    G = dot2_product_add(np.ascontiguousarray(s.G), np.ascontiguousarray(V), np.ascontiguousarray(s.A))
    k = s.num_constraints + 1
    # Dot2's bound per entry, and the rounding of the scaling by 1 - theta below
    bound = 2.0 * UNIT_ROUNDOFF * np.abs(G) + gamma(k) ** 2 * (np.abs(s.G) + np.abs(V) @ np.abs(s.A))
    delta = float(bound.sum(axis=1).max()) * (1.0 + 4.0 * gamma(k))
    out = ConstrainedZonotope(s.c, G, s.A, s.b)
    # the ball about c in the original: the result's certified one less delta (convexity)
    rho = out.inscribed_radius() - delta
    if not rho > 0 or delta / rho >= MAX_SHRINK:
        return s
    return ConstrainedZonotope(s.c, (1.0 - delta / rho) * G, s.A, s.b)
